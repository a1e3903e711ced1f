//! Reading a scenario: the file (size-capped), TOML parsing with located errors, `--set`
//! overrides, and the validation pass that turns problems into located issues.

use std::path::{Path, PathBuf};

use crate::locate::{locate, Location};

use super::Scenario;

/// One problem found in a scenario file.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioIssue {
    /// The file.
    pub file: PathBuf,
    /// Full key path, e.g. `obstacles[1].radius`.
    pub key: String,
    /// What is wrong.
    pub message: String,
    /// Line and column (1-based) where known.
    pub location: Option<Location>,
}

impl std::fmt::Display for ScenarioIssue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(l) = self.location {
            write!(f, ":{}:{}", l.line, l.column)?;
        }
        write!(f, ": {}: {}", self.key, self.message)
    }
}

/// Every problem of a refused scenario file.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", .issues.iter().map(|i| i.to_string()).collect::<Vec<_>>().join("\n"))]
pub struct ScenarioError {
    /// One entry per problem.
    pub issues: Vec<ScenarioIssue>,
}

impl ScenarioError {
    /// One unlocated problem of `file` at `key`.
    fn one(file: &Path, key: &str, message: String) -> Self {
        Self {
            issues: vec![ScenarioIssue {
                file: file.to_path_buf(),
                key: key.to_string(),
                message,
                location: None,
            }],
        }
    }
}

/// Largest scenario file read (bigger input is refused before parsing).
pub const MAX_FILE_BYTES: usize = 1 << 20;

impl Scenario {
    /// Reads, parses and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = read_capped(path).map_err(|m| ScenarioError::one(path, "(file)", m))?;
        Self::parse(&text, path)
    }

    /// Reads a scenario file and applies overrides `key=value` (a dotted key path such as
    /// `training.critic` and a TOML value such as `"single"`, `0.01` or `[1.0]`; a bare word
    /// is taken as a string), then validates the result like the file itself. An override
    /// names a key that must exist in the schema; `key=none` unsets an optional key. Errors name
    /// the override.
    pub fn load_with_overrides(path: &Path, overrides: &[String]) -> Result<Self, ScenarioError> {
        Self::load(path)?.with_overrides(path, overrides)
    }

    /// This scenario with overrides `key=value` applied as [`Scenario::load_with_overrides`]
    /// applies them, validated again; `path` names the scenario's file in errors.
    pub fn with_overrides(self, path: &Path, overrides: &[String]) -> Result<Self, ScenarioError> {
        if overrides.is_empty() {
            return Ok(self);
        }
        let one = |key: &str, message: String| ScenarioError::one(path, key, message);
        let mut table =
            table_of(&self).map_err(|e| one("(document)", format!("cannot re-encode: {e}")))?;
        for o in overrides {
            let Some((key, raw)) = o.split_once('=') else {
                return Err(one(o, "an override is key=value".into()));
            };
            let (key, raw) = (key.trim(), raw.trim());
            let value = toml::from_str::<toml::Table>(&format!("v = {raw}"))
                .ok()
                .and_then(|mut t| t.remove("v"))
                .unwrap_or_else(|| toml::Value::String(raw.to_string()));
            let parts: Vec<&str> = key.split('.').collect();
            if parts.iter().any(|p| p.is_empty()) {
                return Err(one(key, format!("--set {o}: not a dotted key path")));
            }
            let mut at = &mut table;
            for p in &parts[..parts.len() - 1] {
                at = at
                    .entry(p.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                    .as_table_mut()
                    .ok_or_else(|| one(key, format!("--set {o}: {p} is not a table")))?;
            }
            if raw == "none" {
                // `none` unsets an optional key (e.g. `class_k.max_slope=none`).
                at.remove(parts[parts.len() - 1]);
            } else {
                at.insert(parts[parts.len() - 1].to_string(), value);
            }
        }
        let text = toml::to_string(&table)
            .map_err(|e| one("(overrides)", format!("cannot encode: {e}")))?;
        let scenario: Scenario = toml::from_str(&text).map_err(|e| {
            one(
                "(overrides)",
                format!(
                    "--set {}: {}",
                    overrides.join(" --set "),
                    e.message().lines().next().unwrap_or("invalid")
                ),
            )
        })?;
        scenario.validated(path, |key| (format!("{key} (after --set)"), None))
    }

    /// Parses and validates scenario text; `file` names it in errors. A top-level
    /// `extends = "PATH"` (relative to `file`'s folder) takes that scenario file as the base:
    /// this text's tables are merged into the base's key by key, and any other value (arrays
    /// such as `obstacles` included) replaces the base's. A base that cannot be read, or a
    /// chain of `extends` that comes back to a file, is refused naming the file.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        Self::parse_in_chain(text, file, &mut Vec::new())
    }

    /// [`Scenario::parse`], with the files of the `extends` chain that led here.
    fn parse_in_chain(
        text: &str,
        file: &Path,
        chain: &mut Vec<PathBuf>,
    ) -> Result<Self, ScenarioError> {
        if !text.contains("extends") {
            return Self::parse_one(text, file);
        }
        let mut table: toml::Table = toml::from_str(text).map_err(|e| syntax(text, file, &e))?;
        let Some(base) = table.remove("extends") else {
            return Self::parse_one(text, file);
        };
        let at = |message: String| ScenarioError {
            issues: vec![ScenarioIssue {
                file: file.to_path_buf(),
                key: "extends".to_string(),
                message,
                location: locate(text, "extends"),
            }],
        };
        let toml::Value::String(rel) = base else {
            return Err(at("must be the path of the base scenario file".to_string()));
        };
        let here = file.canonicalize().unwrap_or_else(|_| file.to_path_buf());
        chain.push(here);
        let base_path = file.parent().unwrap_or(Path::new(".")).join(&rel);
        let base_text = read_capped(&base_path).map_err(|m| {
            at(format!(
                "the base {} cannot be read: {m}",
                base_path.display()
            ))
        })?;
        let canonical = base_path
            .canonicalize()
            .unwrap_or_else(|_| base_path.clone());
        if chain.contains(&canonical) {
            let names: Vec<String> = chain
                .iter()
                .chain(std::iter::once(&canonical))
                .map(|p| p.display().to_string())
                .collect();
            return Err(at(format!(
                "{} extends back into the chain, a cycle: {}",
                base_path.display(),
                names.join(" -> ")
            )));
        }
        // The base must stand as a scenario of its own; its problems are its file's.
        let base = Self::parse_in_chain(&base_text, &base_path, chain)?;
        let mut merged =
            table_of(&base).map_err(|e| at(format!("cannot re-encode the base: {e}")))?;
        merge(&mut merged, table);
        let merged_text =
            toml::to_string(&merged).map_err(|e| at(format!("cannot encode: {e}")))?;
        // Problems of the merged scenario are located in this file where it sets the key, else
        // in the base's.
        Self::parse_one(&merged_text, file).map_err(|e| ScenarioError {
            issues: e
                .issues
                .into_iter()
                .map(|i| match locate(text, &i.key) {
                    Some(l) => ScenarioIssue {
                        location: Some(l),
                        ..i
                    },
                    None => ScenarioIssue {
                        location: locate(&base_text, &i.key),
                        file: base_path.clone(),
                        ..i
                    },
                })
                .collect(),
        })
    }

    /// Parses and validates the text of one file (no `extends`).
    fn parse_one(text: &str, file: &Path) -> Result<Self, ScenarioError> {
        let scenario: Scenario = toml::from_str(text).map_err(|e| syntax(text, file, &e))?;
        scenario.validated(file, |key| (key.to_string(), locate(text, key)))
    }

    /// Every semantic problem of a scenario built or changed in code (as the file loaders check
    /// it): `Ok` when there is none. `Trainer::new` calls it, so a crate user's scenario is
    /// refused with the setting named, never a panic.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.clone()
            .validated(Path::new("(scenario in memory)"), |key| {
                (key.to_string(), None)
            })
            .map(|_| ())
    }

    /// The scenario itself, or every semantic problem of it as an issue of `file`; `name` gives
    /// each problem's key as shown and its location.
    fn validated(
        self,
        file: &Path,
        name: impl Fn(&str) -> (String, Option<Location>),
    ) -> Result<Self, ScenarioError> {
        let problems = self.problems();
        if problems.is_empty() {
            return Ok(self);
        }
        let issues = problems
            .into_iter()
            .map(|(key, message)| {
                let (key, location) = name(&key);
                ScenarioIssue {
                    file: file.to_path_buf(),
                    key,
                    message,
                    location,
                }
            })
            .collect();
        Err(ScenarioError { issues })
    }
}

/// The text of a scenario file, refusing one over [`MAX_FILE_BYTES`] or not UTF-8.
fn read_capped(path: &Path) -> Result<String, String> {
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    if bytes.len() > MAX_FILE_BYTES {
        return Err(format!(
            "{} bytes, larger than the {MAX_FILE_BYTES}-byte limit",
            bytes.len()
        ));
    }
    String::from_utf8(bytes).map_err(|e| format!("not UTF-8 text: {e}"))
}

/// A TOML syntax error of `text`, located.
fn syntax(text: &str, file: &Path, e: &toml::de::Error) -> ScenarioError {
    ScenarioError {
        issues: vec![ScenarioIssue {
            file: file.to_path_buf(),
            key: e.span().map_or_else(
                || "(document)".to_string(),
                |s| crate::locate::key_at(text, s.start),
            ),
            message: e
                .message()
                .lines()
                .next()
                .unwrap_or("invalid TOML")
                .to_string(),
            location: e.span().map(|s| Location::at_offset(text, s.start)),
        }],
    }
}

/// `scenario` as a TOML table to change and parse again: its serialized form, with
/// `evaluation.seeds` put back (it is not serialized, belonging to the study rather than the
/// run), so that overrides and `extends` children see it and may replace or unset it.
fn table_of(scenario: &Scenario) -> Result<toml::Table, toml::ser::Error> {
    let mut table = toml::Table::try_from(scenario)?;
    if let (Some(seeds), Some(toml::Value::Table(evaluation))) =
        (scenario.evaluation.seeds, table.get_mut("evaluation"))
    {
        evaluation.insert("seeds".to_string(), toml::Value::Integer(seeds as i64));
    }
    Ok(table)
}

/// Merges `over` into `base`: tables key by key, every other value replaced.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}
