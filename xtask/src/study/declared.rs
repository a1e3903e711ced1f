//! The study's claims as declared in `claims.toml` at the workspace root, before the run: each
//! claim's id, experiment, family, metric, comparison, direction, threshold and margin. The
//! file's hash and the commit go into `summary.json`, so that a verdict can be traced to the
//! declaration it was decided against. Bad input is refused with the file, the claim and the key.

use std::collections::BTreeSet;
use std::path::Path;

use amcbf_ddpg::Method;
use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::study::exact::Direction;
use crate::study::experiment::Experiment;
use crate::study::metric::Metric;

/// Which family a claim belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum Family {
    /// The paper's questions: decided under Holm's correction over the whole family.
    Primary,
    /// Reported with its p-value and no verdict.
    Exploratory,
}

/// A method's runs on the experiment's own scenario, or on one of its variants.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct Arm {
    pub(crate) method: Method,
    /// `None` for the experiment's own scenario.
    pub(crate) variant: Option<String>,
}

impl Arm {
    /// `method` or `method@variant`.
    fn parse(text: &str) -> Result<Arm, String> {
        let (m, variant) = match text.split_once('@') {
            Some((m, v)) if !v.is_empty() => (m, Some(v.to_string())),
            Some(_) => return Err(format!("`{text}`: no variant after `@`")),
            None => (text, None),
        };
        let method = Method::parse(m).ok_or_else(|| {
            let known: Vec<&str> = Method::ALL
                .iter()
                .chain(&Method::EXTRA)
                .map(|m| m.name())
                .collect();
            format!("unknown method `{m}` (one of {})", known.join(", "))
        })?;
        Ok(Arm { method, variant })
    }

    /// How files and the report name it: `method` or `method@variant`.
    pub(crate) fn label(&self) -> String {
        match &self.variant {
            Some(v) => format!("{}@{v}", self.method.name()),
            None => self.method.name().to_string(),
        }
    }
}

/// What a claim tests.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum Test {
    /// `A - B` per seed, against `threshold` in `direction`; equivalence within `margin` where
    /// one is declared. Several `b` are one set of runs (a copied method), checked equal.
    Paired {
        metric: Vec<Metric>,
        a: Arm,
        b: Vec<Arm>,
        direction: Direction,
        threshold: f64,
        margin: Option<f64>,
    },
    /// `A` per seed against `threshold` in `direction`.
    Level {
        metric: Vec<Metric>,
        a: Arm,
        direction: Direction,
        threshold: f64,
    },
    /// Every learned class-K function of AM-CBF is class-K and further than `threshold` from a
    /// straight line: a description of every seed's function, not a test.
    Shape { threshold: f64 },
}

/// One declared claim.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Declared {
    pub(crate) id: String,
    pub(crate) experiment: Experiment,
    pub(crate) family: Family,
    pub(crate) statement: String,
    pub(crate) test: Test,
}

/// Where the declaration came from, as `summary.json` records it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct ClaimsSource {
    /// The family-wise error rate of the primary family.
    pub(crate) alpha: f64,
    /// `git describe --always --dirty` of the workspace when the summary was made (`unknown`
    /// outside a git checkout).
    pub(crate) commit: String,
    /// FNV-1a of the file's bytes.
    pub(crate) file_hash: String,
}

/// The whole declaration.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Declaration {
    pub(crate) claims: Vec<Declared>,
    pub(crate) source: ClaimsSource,
}

/// One or several values of a key.
#[derive(Deserialize)]
#[serde(untagged)]
enum OneOrMany {
    One(String),
    Many(Vec<String>),
}

impl OneOrMany {
    fn into_vec(self) -> Vec<String> {
        match self {
            OneOrMany::One(s) => vec![s],
            OneOrMany::Many(v) => v,
        }
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    alpha: f64,
    #[serde(rename = "claim", default)]
    claims: Vec<RawClaim>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
enum Kind {
    Paired,
    Level,
    Shape,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawClaim {
    id: String,
    experiment: String,
    family: Family,
    kind: Kind,
    statement: String,
    /// Why the claim is in its family, with its margin: for readers of the file only.
    #[allow(dead_code)]
    why: String,
    metric: Option<OneOrMany>,
    a: Option<String>,
    b: Option<OneOrMany>,
    direction: Option<Direction>,
    threshold: Option<f64>,
    margin: Option<f64>,
}

impl Declaration {
    /// Reads and checks `path`; an error names the file, the claim and the key.
    pub(crate) fn load(path: &Path) -> anyhow::Result<Declaration> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        let text = std::str::from_utf8(&bytes)
            .with_context(|| format!("{}: not UTF-8", path.display()))?;
        let file: File =
            toml::from_str(text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        anyhow::ensure!(
            file.alpha.is_finite() && file.alpha > 0.0 && file.alpha < 0.5,
            "{}: alpha must be in (0, 0.5), got {}",
            path.display(),
            file.alpha
        );
        let mut ids = BTreeSet::new();
        let mut claims = Vec::with_capacity(file.claims.len());
        for (k, raw) in file.claims.into_iter().enumerate() {
            let at = format!("{}: claim {} (`{}`)", path.display(), k + 1, raw.id);
            anyhow::ensure!(ids.insert(raw.id.clone()), "{at}: id given twice");
            claims.push(raw.check().map_err(|e| anyhow::anyhow!("{at}: {e}"))?);
        }
        Ok(Declaration {
            claims,
            source: ClaimsSource {
                alpha: file.alpha,
                commit: crate::workspace::commit(path.parent().unwrap_or(Path::new("."))),
                file_hash: amcbf_nets::Fnv1a::of(&bytes),
            },
        })
    }
}

impl RawClaim {
    fn check(self) -> Result<Declared, String> {
        let experiment = Experiment::of_name(&self.experiment).ok_or_else(|| {
            format!(
                "experiment: unknown `{}` (optimality, stability or feasibility)",
                self.experiment
            )
        })?;
        if !self.id.starts_with(&format!("{experiment}.")) {
            return Err(format!("id: must start with `{experiment}.`"));
        }
        let threshold = self.threshold.unwrap_or(0.0);
        if !threshold.is_finite() {
            return Err(format!("threshold: must be finite, got {threshold}"));
        }
        if let Some(m) = self.margin {
            if !(m.is_finite() && m > 0.0) {
                return Err(format!("margin: must be positive and finite, got {m}"));
            }
        }
        let names = self.metric.map(OneOrMany::into_vec);
        let has_metric = names.is_some();
        let metric = || metrics_of(names.as_deref());
        let a = || -> Result<Arm, String> {
            Arm::parse(self.a.as_deref().ok_or("a: missing (the method tested)")?)
                .map_err(|e| format!("a: {e}"))
        };
        let direction = self
            .direction
            .ok_or_else(|| "direction: missing (`greater` or `less`)".to_string());
        let test = match self.kind {
            Kind::Paired => {
                let b = arms_of(self.b)?;
                Test::Paired {
                    metric: metric()?,
                    a: a()?,
                    b,
                    direction: direction?,
                    threshold,
                    margin: self.margin,
                }
            }
            Kind::Level => {
                if self.b.is_some() || self.margin.is_some() {
                    return Err("a level claim has no `b` and no `margin`".to_string());
                }
                Test::Level {
                    metric: metric()?,
                    a: a()?,
                    direction: direction?,
                    threshold,
                }
            }
            Kind::Shape => {
                if has_metric || self.a.is_some() || self.b.is_some() {
                    return Err("a shape claim has no `metric`, `a` or `b`".to_string());
                }
                Test::Shape { threshold }
            }
        };
        if matches!(test, Test::Shape { .. }) && self.family == Family::Primary {
            return Err("family: a shape claim has no test and cannot be primary".to_string());
        }
        Ok(Declared {
            id: self.id,
            experiment,
            family: self.family,
            statement: self.statement,
            test,
        })
    }
}

/// A claim's metric: one name, or a list of names to sum.
fn metrics_of(names: Option<&[String]>) -> Result<Vec<Metric>, String> {
    let names = names.unwrap_or_default();
    if names.is_empty() {
        return Err("metric: missing (a metric name, or a list to sum)".to_string());
    }
    names
        .iter()
        .map(|n| Metric::parse(n).ok_or_else(|| format!("metric: unknown `{n}`")))
        .collect()
}

/// A paired claim's `b`: one method (or arm), or several declared as one set of runs.
fn arms_of(b: Option<OneOrMany>) -> Result<Vec<Arm>, String> {
    let b: Vec<Arm> = b
        .ok_or("b: missing (the method compared with)")?
        .into_vec()
        .iter()
        .map(|t| Arm::parse(t).map_err(|e| format!("b: {e}")))
        .collect::<Result<_, _>>()?;
    if b.is_empty() {
        return Err("b: empty".to_string());
    }
    Ok(b)
}

/// The project's declared claims, `claims.toml` at the workspace root.
pub(crate) fn project() -> anyhow::Result<Declaration> {
    Declaration::load(&crate::workspace::project_root().join("claims.toml"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_committed_file_loads_and_bad_values_name_their_claim_and_key() {
        let root = crate::workspace::project_root();
        let d = Declaration::load(&root.join("claims.toml")).unwrap();
        assert_eq!(d.source.alpha, 0.05);
        assert_eq!(d.source.file_hash.len(), 16);
        let primary = d.claims.iter().filter(|c| c.family == Family::Primary);
        assert_eq!(primary.count(), 13);
        let dir = std::env::temp_dir().join(format!("amcbf-claims-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let text = std::fs::read_to_string(root.join("claims.toml")).unwrap();
        let first = "id = \"optimality.return\"";
        assert!(text.contains(first));
        for (bad, what) in [
            (text.replace("alpha = 0.05", "alpha = 0.7"), "alpha"),
            (
                text.replacen("a = \"amcbf\"", "a = \"amcbff\"", 1),
                "unknown method `amcbff`",
            ),
            (
                text.replacen("metric = \"mean_return\"", "metric = \"return\"", 1),
                "metric: unknown `return`",
            ),
            (
                text.replacen("margin = 3.0", "margin = -1.0", 1),
                "margin: must be positive",
            ),
            (
                text.replacen(
                    "id = \"optimality.tuned_baseline\"",
                    "id = \"optimality.return\"",
                    1,
                ),
                "id given twice",
            ),
            (
                text.replacen("experiment = \"optimality\"", "experiment = \"optimal\"", 1),
                "unknown `optimal`",
            ),
            (format!("{text}\nunknown_key = 1.0\n"), "unknown_key"),
        ] {
            let p = dir.join("claims.toml");
            std::fs::write(&p, bad).unwrap();
            let err = format!("{:#}", Declaration::load(&p).unwrap_err());
            assert!(
                err.contains(what) && err.contains("claims.toml"),
                "{what}: {err}"
            );
        }
        std::fs::remove_dir_all(dir).unwrap();
    }
}
