//! OFF / COFF meshes.

use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::Path;

use super::{TriangleMesh, check_file, finish};
use crate::error::{Error, Result};

/// Reads an OFF mesh (`OFF`, or `COFF` with per-vertex colours).
///
/// Layout: the header keyword (the counts may follow on the same line), then
/// `vertex_count face_count edge_count`, the vertices `x y z` (`COFF`: `x y z r g b [a]`), and
/// the faces `n i_0 … i_{n−1}` with 0-based indices; polygons are fan-triangulated
/// (i_0, i_k, i_{k+1}); tokens after a face's indices (face colours) are ignored. `#` starts a
/// comment. COFF colours written with a decimal point are taken as [0, 1] floats, integer ones
/// as 0–255 codes.
pub fn read_off(path: &Path) -> Result<TriangleMesh> {
    check_file(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut lines = OffLines::new(BufReader::new(file), path);
    let header = lines.next_line()?;
    let keyword = header.first().map(String::as_str).unwrap_or("");
    let coloured = match keyword {
        "OFF" => false,
        "COFF" => true,
        _ => return Err(lines.error(format!("expected an OFF or COFF header, found '{keyword}'"))),
    };
    let counts = if header.len() > 1 {
        header[1..].to_vec()
    } else {
        lines.next_line()?
    };
    let [nv, nf] = [0, 1].map(|k| counts.get(k).and_then(|s| s.parse::<usize>().ok()));
    let (Some(nv), Some(nf)) = (nv, nf) else {
        return Err(lines.error("expected 'vertex_count face_count edge_count'"));
    };
    let mut mesh = TriangleMesh::default();
    let mut colours = Vec::new();
    for _ in 0..nv {
        let tokens = lines.next_line()?;
        mesh.vertices.push(lines.floats(&tokens, 0)?);
        if coloured {
            colours.push(lines.colour(&tokens)?);
        }
    }
    for _ in 0..nf {
        let tokens = lines.next_line()?;
        fan_triangulate(&lines.face(&tokens)?, &mut mesh.triangles);
    }
    mesh.vertex_colors = coloured.then_some(colours);
    finish(path, mesh)
}

/// Appends the fan triangles (p_0, p_k, p_{k+1}) of polygon `p`.
fn fan_triangulate(p: &[u32], out: &mut Vec<[u32; 3]>) {
    for k in 1..p.len().saturating_sub(1) {
        out.push([p[0], p[k], p[k + 1]]);
    }
}

/// Line reader for OFF files: skips blank lines and `#` comments, tracks line numbers.
struct OffLines<'a, R> {
    reader: R,
    path: &'a Path,
    line: usize,
}

impl<'a, R: BufRead> OffLines<'a, R> {
    fn new(reader: R, path: &'a Path) -> Self {
        Self {
            reader,
            path,
            line: 0,
        }
    }

    fn error(&self, reason: impl std::fmt::Display) -> Error {
        Error::input(self.path, format!("line {}: {reason}", self.line))
    }

    /// The whitespace-separated tokens of the next non-empty, non-comment line.
    fn next_line(&mut self) -> Result<Vec<String>> {
        let mut text = String::new();
        loop {
            text.clear();
            self.line += 1;
            let n = self
                .reader
                .read_line(&mut text)
                .map_err(|e| Error::io(self.path, e))?;
            if n == 0 {
                return Err(self.error("unexpected end of file"));
            }
            let content = text.split('#').next().unwrap_or("");
            let tokens: Vec<String> = content.split_whitespace().map(str::to_owned).collect();
            if !tokens.is_empty() {
                return Ok(tokens);
            }
        }
    }

    /// Three floats from `tokens[first..]`.
    fn floats(&self, tokens: &[String], first: usize) -> Result<[f64; 3]> {
        let mut out = [0.0; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let t = tokens
                .get(first + k)
                .ok_or_else(|| self.error("expected three numbers"))?;
            *o = t
                .parse()
                .map_err(|_| self.error(format!("'{t}' is not a number")))?;
        }
        Ok(out)
    }

    /// The COFF colour after a vertex's coordinates, scaled to [0, 1].
    fn colour(&self, tokens: &[String]) -> Result<[f32; 3]> {
        let c = self.floats(tokens, 3)?;
        let integer_codes = tokens[3..6].iter().all(|t| !t.contains(['.', 'e', 'E']));
        let scale = if integer_codes { 255.0 } else { 1.0 };
        Ok(c.map(|x| (x / scale).clamp(0.0, 1.0) as f32))
    }

    /// The vertex indices of a face line `n i_0 … i_{n−1}` (n ≥ 3).
    fn face(&self, tokens: &[String]) -> Result<Vec<u32>> {
        let n: usize = tokens[0]
            .parse()
            .map_err(|_| self.error("expected a face vertex count"))?;
        if n < 3 || tokens.len() - 1 < n {
            return Err(self.error(format!("a face needs at least 3 indices (got count {n})")));
        }
        tokens[1..=n]
            .iter()
            .map(|t| {
                t.parse::<u32>()
                    .map_err(|_| self.error(format!("'{t}' is not a vertex index")))
            })
            .collect()
    }
}
