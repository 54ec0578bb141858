//! Where in a scene file a byte offset lies: its line and the key path of the value there
//! (`object[1].model`), for one-line errors of the form `FILE:LINE: KEY: MESSAGE`.

use std::fmt;

/// An error in a scene file, at a line, under a key.
#[derive(Debug)]
pub struct SceneError {
    /// The scene file as given on the command line.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// Dotted key path with array indices, `object[1].model`; empty for the whole file.
    pub key: String,
    pub message: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let message = self.message.replace('\n', " ");
        if self.key.is_empty() {
            write!(f, "{}:{}: {message}", self.file, self.line)
        } else {
            write!(f, "{}:{}: {}: {message}", self.file, self.line, self.key)
        }
    }
}

impl std::error::Error for SceneError {}

/// The text of a scene file, to turn byte offsets into lines and key paths.
pub struct Source<'a> {
    pub file: &'a str,
    pub text: &'a str,
}

impl Source<'_> {
    /// An error at byte `offset` (clamped to the text).
    pub fn error_at(&self, offset: usize, message: impl Into<String>) -> SceneError {
        let (line, key) = self.locate(offset.min(self.text.len()));
        SceneError {
            file: self.file.to_string(),
            line,
            key,
            message: message.into(),
        }
    }

    /// An error at the start of `span`.
    pub fn error(&self, span: std::ops::Range<usize>, message: impl Into<String>) -> SceneError {
        self.error_at(span.start, message)
    }

    /// An error about the key `key` of the table whose span is `span` (a missing key or a
    /// combination of keys): the line of the table, the table's path plus `key`.
    pub fn error_in(
        &self,
        span: std::ops::Range<usize>,
        key: &str,
        message: impl Into<String>,
    ) -> SceneError {
        let mut e = self.error_at(span.start, message);
        let table = self.table_path(e.line);
        e.key = join(&table, key);
        e
    }

    /// The 1-based line of `offset` and the key path of the value on it.
    fn locate(&self, offset: usize) -> (usize, String) {
        let line = self.text[..offset].matches('\n').count() + 1;
        let table = self.table_path(line);
        let lines: Vec<&str> = self.text.lines().collect();
        let key = (0..line.min(lines.len()))
            .rev()
            .map(|i| lines[i])
            .take_while(|l| header(l).is_none())
            .find_map(key_of)
            .unwrap_or_default();
        (line, join(&table, &key))
    }

    /// The path of the table that line `line` (1-based) belongs to: the last header at or
    /// above it, with the index of an array-of-tables entry (`object[1]`, `camera.view[0]`).
    fn table_path(&self, line: usize) -> String {
        let mut counts: Vec<(String, usize)> = Vec::new();
        let mut path = String::new();
        for l in self.text.lines().take(line) {
            match header(l) {
                Some((name, true)) => {
                    let n = match counts.iter_mut().find(|(k, _)| *k == name) {
                        Some((_, c)) => {
                            *c += 1;
                            *c
                        }
                        None => {
                            counts.push((name.clone(), 0));
                            0
                        }
                    };
                    path = format!("{name}[{n}]");
                }
                Some((name, false)) => path = name,
                None => {}
            }
        }
        path
    }
}

fn join(table: &str, key: &str) -> String {
    match (table.is_empty(), key.is_empty()) {
        (true, _) => key.to_string(),
        (false, true) => table.to_string(),
        (false, false) => format!("{table}.{key}"),
    }
}

/// `[name]` → `(name, false)`, `[[name]]` → `(name, true)`; `None` for other lines.
fn header(line: &str) -> Option<(String, bool)> {
    let l = line.split('#').next().unwrap_or("").trim();
    if let Some(inner) = l.strip_prefix("[[").and_then(|r| r.strip_suffix("]]")) {
        return Some((inner.trim().to_string(), true));
    }
    let inner = l.strip_prefix('[')?.strip_suffix(']')?;
    let name = inner.trim();
    let is_name = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.');
    is_name.then(|| (name.to_string(), false))
}

/// The bare key a line assigns (`key = …`), if it starts with one.
fn key_of(line: &str) -> Option<String> {
    let (key, _) = line.split_once('=')?;
    let key = key.trim();
    let bare = !key.is_empty()
        && key
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-' || c == '.');
    bare.then(|| key.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "[simulation]\ndt = 0.01\n\n[[object]]\nmodel = \"a\"\n\n[[object]]\nname = \"b\"\nmodel = \"c\"\n";

    #[test]
    fn lines_and_paths_follow_headers_and_array_indices() {
        let src = Source {
            file: "s.toml",
            text: TEXT,
        };
        let at = |needle: &str| TEXT.find(needle).unwrap();
        let e = src.error_at(at("0.01"), "bad");
        assert_eq!((e.line, e.key.as_str()), (2, "simulation.dt"));
        let e = src.error_at(at("\"c\""), "bad");
        assert_eq!((e.line, e.key.as_str()), (9, "object[1].model"));
        let e = src.error_at(at("\"a\""), "bad");
        assert_eq!((e.line, e.key.as_str()), (5, "object[0].model"));
        assert_eq!(e.to_string(), "s.toml:5: object[0].model: bad");
        let e = src.error_in(at("name")..at("name") + 1, "radius", "missing");
        assert_eq!(e.key, "object[1].radius");
    }
}
