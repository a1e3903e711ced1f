//! Where a key sits in a TOML text, so that a semantic error can name its line and column.
//!
//! A light scan, not a parser: it follows `[table]` and `[[array]]` headers, `key = value` lines
//! (dotted keys included) and one level of inline tables, which covers every scenario file this
//! project writes. Keys it cannot place get no location.

/// A 1-based line and column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Location {
    /// Line, from 1.
    pub line: usize,
    /// Column, from 1 (in characters).
    pub column: usize,
}

impl Location {
    /// The location of byte `offset` in `text`.
    pub fn at_offset(text: &str, offset: usize) -> Self {
        let mut offset = offset.min(text.len());
        while !text.is_char_boundary(offset) {
            offset -= 1;
        }
        let before = &text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
        Self { line, column }
    }
}

/// Every key path of `text` with its location (first occurrence wins).
fn index(text: &str) -> Vec<(String, Location)> {
    let mut out: Vec<(String, Location)> = Vec::new();
    let mut table = String::new();
    let mut arrays: Vec<(String, usize)> = Vec::new();
    for (ln, raw) in text.lines().enumerate() {
        let line = raw.split('#').next().unwrap_or("");
        let trimmed = line.trim();
        let indent = line.len() - line.trim_start().len();
        let at = |col: usize| Location {
            line: ln + 1,
            column: col + 1,
        };
        if let Some(name) = trimmed
            .strip_prefix("[[")
            .and_then(|s| s.strip_suffix("]]"))
        {
            let name = name.trim().to_string();
            let count = match arrays.iter_mut().find(|(n, _)| *n == name) {
                Some((_, c)) => {
                    *c += 1;
                    *c - 1
                }
                None => {
                    arrays.push((name.clone(), 1));
                    0
                }
            };
            table = format!("{name}[{count}]");
            out.push((table.clone(), at(indent)));
        } else if let Some(name) = trimmed.strip_prefix('[').and_then(|s| s.strip_suffix(']')) {
            table = name.trim().to_string();
            out.push((table.clone(), at(indent)));
        } else if let Some((key, value)) = trimmed.split_once('=') {
            let key = key.trim().trim_matches('"');
            let path = if table.is_empty() {
                key.to_string()
            } else {
                format!("{table}.{key}")
            };
            out.push((path.clone(), at(indent)));
            // One level of inline table: `key = { a = 1, b = 2 }`.
            let v = value.trim();
            if let Some(inner) = v.strip_prefix('{') {
                let base = line.find('{').unwrap_or(0) + 1;
                let mut offset = base;
                for part in inner.trim_end_matches('}').split(',') {
                    if let Some((k, _)) = part.split_once('=') {
                        let col = offset + (part.len() - part.trim_start().len());
                        out.push((format!("{path}.{}", k.trim()), at(col)));
                    }
                    offset += part.len() + 1;
                }
            }
        }
    }
    out
}

/// The location of `key` (e.g. `obstacles[1].radius`), or of its longest known prefix.
pub fn locate(text: &str, key: &str) -> Option<Location> {
    let idx = index(text);
    let mut k = key.to_string();
    loop {
        if let Some((_, l)) = idx.iter().find(|(p, _)| *p == k) {
            return Some(*l);
        }
        // An element of an inline array (`lower[1]`) is on its key's line.
        let cut = if k.ends_with(']') {
            k.rfind('[')?
        } else {
            k.rfind('.')?
        };
        k.truncate(cut);
    }
}

/// The key path at byte `offset` of `text` (the key on that line, else the enclosing table).
pub fn key_at(text: &str, offset: usize) -> String {
    let here = Location::at_offset(text, offset);
    let line = here.line;
    let idx = index(text);
    // The key on this line that starts closest before the offset (inline tables hold several).
    let on_line = idx.iter().filter(|(_, l)| l.line == line);
    let before = on_line
        .clone()
        .filter(|(_, l)| l.column <= here.column)
        .max_by_key(|(_, l)| l.column);
    if let Some((p, _)) = before.or_else(|| on_line.clone().next()) {
        return p.clone();
    }
    idx.iter()
        .rev()
        .find(|(_, l)| l.line < line)
        .map_or_else(|| "(document)".to_string(), |(p, _)| p.clone())
}
