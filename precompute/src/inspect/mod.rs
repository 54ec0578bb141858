//! `inspect`: a readable (or JSON) summary of a model file.

pub mod plot;

use std::path::Path;

use pienerf_runtime::ReducedModel;
use pienerf_runtime::io::model_h5::{self, FullSpace};
use serde_json::{Value, json};

use crate::error::Result;

/// What `inspect` reports about a model file.
pub struct Summary {
    pub model: ReducedModel,
    pub full: Option<FullSpace>,
    pub file_bytes: u64,
}

/// The capture record for `--json`: up, ground, region size, selected splats, summary.
fn capture_json(c: &pienerf_runtime::model::capture::Capture) -> Value {
    let summary: serde_json::Map<String, Value> = c
        .summary
        .iter()
        .map(|(k, v)| (k.clone(), json!(v)))
        .collect();
    json!({
        "up": c.up,
        "ground": c.ground.map(|g| json!({ "height": g.height, "normal": g.normal })),
        "region": { "origin": c.region.origin, "cell": c.region.cell, "dims": c.region.dims,
                    "cells_inside": c.region.count() },
        "selected_splats": c.selected_splats.as_ref().map(|v| v.iter().filter(|&&b| b).count()),
        "summary": summary,
    })
}

/// The capture record's lines of the text summary.
fn write_capture(s: &mut String, c: &pienerf_runtime::model::capture::Capture) {
    use std::fmt::Write;
    let ground = c.ground.map_or("none".to_string(), |g| {
        format!("height {:.6} along {:?}", g.height, g.normal)
    });
    let _ = writeln!(s, "  capture      up {:?}, ground {ground}", c.up);
    let _ = writeln!(
        s,
        "               region {:?} cells of {:.5} ({} inside){}",
        c.region.dims,
        c.region.cell,
        c.region.count(),
        c.selected_splats
            .as_ref()
            .map(|v| format!(
                ", {} of {} splats selected",
                v.iter().filter(|&&b| b).count(),
                v.len()
            ))
            .unwrap_or_default()
    );
    for (name, value) in &c.summary {
        let _ = writeln!(s, "               {name} {value}");
    }
}

/// Loads the summary of the model at `path` (HDF5).
pub fn load(path: &Path) -> Result<Summary> {
    let model = model_h5::read_model(path)?;
    let full = model_h5::read_full_space(path)?;
    let file_bytes = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
    Ok(Summary {
        model,
        full,
        file_bytes,
    })
}

impl Summary {
    /// Bytes of per-IP mode data the runtime keeps in memory (f32).
    pub fn mode_data_bytes(&self) -> usize {
        let m = &self.model.modes;
        4 * (m.displacement.len() + m.gradient.len() + m.hessian.len())
    }

    /// The machine-readable summary (`--json`).
    pub fn to_json(&self) -> Value {
        let m = &self.model;
        let p = &m.provenance;
        let seconds: serde_json::Map<String, Value> = p
            .stage_seconds
            .iter()
            .map(|(k, v)| (k.clone(), json!(v)))
            .collect();
        json!({
            "format_version": m.format_version,
            "ips": m.ips.len(),
            "pinned_ips": m.ips.pinned.iter().filter(|&&p| p).count(),
            "kernels": self.full.as_ref().map(|f| f.kernel_radius.len()),
            "dofs": self.full.as_ref().map(|f| f.stiffness.nrows),
            "basis": self.full.as_ref().map(|f| f.basis.clone()),
            "stiffness_nnz": self.full.as_ref().map(|f| f.stiffness.nnz()),
            "modes": m.modes.count(),
            "rigid_modes": m.modes.rigid_modes,
            "eigenvalues": m.modes.eigenvalues,
            "frequencies_hz": m.modes.frequencies_hz(),
            "residuals": self.full.as_ref().map(|f| f.residuals.clone()),
            "estimated_relative_error": self.estimate(),
            "cubature_points": m.cubature.ip_index.len(),
            "cubature_training_error": m.cubature.training_error,
            "scale_m_per_unit": m.scale,
            "total_volume_m3": m.ips.volume.iter().sum::<f64>(),
            "mass_kg": m.rigid.mass,
            "center_of_mass": m.rigid.center_of_mass,
            "inertia_kg_m2": m.rigid.inertia,
            "file_bytes": self.file_bytes,
            "mode_data_bytes": self.mode_data_bytes(),
            "capture": m.capture.as_ref().map(capture_json),
            "seconds": seconds,
            "provenance": {
                "tool": p.tool, "command_line": p.command_line,
                "input_file": p.input_file, "created_utc": p.created_utc,
            },
        })
    }

    /// The human-readable summary (with the capture record's summary, when there is one).
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let m = &self.model;
        let p = &m.provenance;
        let mut s = String::new();
        let _ = writeln!(s, "pienerf model (format version {})", m.format_version);
        let _ = writeln!(s, "  created      {} by {}", p.created_utc, p.tool);
        let _ = writeln!(s, "  input        {}", p.input_file);
        let _ = writeln!(s, "  command      {}", p.command_line);
        let pinned = m.ips.pinned.iter().filter(|&&p| p).count();
        let _ = writeln!(
            s,
            "  IPs          {} ({pinned} pinned), volume {:.6} m³, mass {:.6} kg",
            m.ips.len(),
            m.ips.volume.iter().sum::<f64>(),
            m.rigid.mass
        );
        if let Some(f) = &self.full {
            let _ = writeln!(
                s,
                "  kernels      {} ({} basis), {} DOFs, K has {} non-zeros",
                f.kernel_radius.len(),
                f.basis,
                f.stiffness.nrows,
                f.stiffness.nnz()
            );
        }
        let _ = writeln!(s, "  cubature     {} points", m.cubature.ip_index.len());
        if let Some(c) = &m.capture {
            write_capture(&mut s, c);
        }
        let _ = writeln!(
            s,
            "  memory       file {:.1} MB, runtime mode data {:.1} MB",
            self.file_bytes as f64 / 1e6,
            self.mode_data_bytes() as f64 / 1e6
        );
        if !p.stage_seconds.is_empty() {
            let stages: Vec<String> = p
                .stage_seconds
                .iter()
                .map(|(k, v)| format!("{k} {v:.2}"))
                .collect();
            let _ = writeln!(s, "  seconds      {}", stages.join(", "));
        }
        let _ = writeln!(
            s,
            "  modes        {} ({} rigid)",
            m.modes.count(),
            m.modes.rigid_modes
        );
        let estimate = self.estimate();
        let header = if estimate.is_some() {
            "   est. error"
        } else {
            ""
        };
        let _ = writeln!(
            s,
            "     #   frequency (Hz)    eigenvalue (rad²/s²)   residual{header}"
        );
        let residuals = self.full.as_ref().map(|f| &f.residuals);
        for (i, (f, l)) in m
            .modes
            .frequencies_hz()
            .iter()
            .zip(&m.modes.eigenvalues)
            .enumerate()
        {
            let kind = if i < m.modes.rigid_modes {
                " rigid"
            } else {
                ""
            };
            let res = residuals
                .and_then(|r| r.get(i))
                .map_or("-".to_string(), |r| format!("{r:.1e}"));
            let est = estimate
                .and_then(|e| e.get(i))
                .map_or(String::new(), |e| format!("   {:9.2}%", 100.0 * e));
            let _ = writeln!(s, "  {i:4}   {f:14.4}    {l:20.6e}   {res}{est}{kind}");
        }
        if let Some(e) = estimate {
            let _ = writeln!(
                s,
                "  est. error   worst {:.2}% (two-level Richardson, build --error-estimate)",
                100.0 * crate::accuracy::worst(e)
            );
        }
        s
    }

    /// The stored per-mode error estimate (`/modes/estimated_relative_error`), if any.
    pub fn estimate(&self) -> Option<&Vec<f64>> {
        self.full
            .as_ref()
            .and_then(|f| f.estimated_relative_error.as_ref())
    }
}
