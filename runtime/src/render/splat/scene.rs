//! A captured scene's splats: the body the model's capture record selects moves with the
//! model, every other splat (ground, background, floaters) stays at rest, and all of them go
//! through the rasterizer as **one** cloud, so each tile's depth sort orders body and background
//! together and occlusion between them is correct.
//!
//! Only the selected splats are bound to IPs ([`SplatBinding`]); the background's rest centres
//! are kept once and copied through unchanged (F = I) each frame. Without a selection (a model
//! with no capture record, or one without `selected_splats`) every splat is bound, exactly as
//! [`SplatBinding`] alone does. Per frame nothing is allocated once the buffers have grown, and
//! the copy is parallel (rayon, whatever pool the caller runs in).

use rayon::prelude::*;

use super::bind::SplatBinding;
use super::{DeformedSplats, IDENTITY, SplatCloud};
use crate::error::{Error, Result};
use crate::model::ReducedModel;
use crate::model::state::State;
use crate::warp::deformer::{DeformedIp, Deformer};

/// Splats per parallel task of the per-frame copy.
const CHUNK: usize = 4096;
/// `body_of` entry of a background splat.
const STATIC: u32 = u32::MAX;

/// The body's binding, and where its splats sit in the whole scene's cloud.
#[derive(Clone, Debug)]
pub struct SceneBinding {
    body: SplatBinding,
    /// With a selection: per splat of the cloud, its index among the body's splats, or
    /// [`STATIC`]; with the rest centres of every splat (scene units).
    split: Option<Split>,
    body_out: DeformedSplats,
}

#[derive(Clone, Debug)]
struct Split {
    body_of: Vec<u32>,
    rest: Vec<[f32; 3]>,
}

impl SceneBinding {
    /// Binds `cloud` to `model`, splitting it by the capture record's `selected_splats` when
    /// there is one. Errors when the selection's length is not the cloud's splat count, or it
    /// selects no splat.
    pub fn from_model(model: &ReducedModel, cloud: &SplatCloud) -> Result<Self> {
        let selected = model
            .capture
            .as_ref()
            .and_then(|c| c.selected_splats.as_deref());
        Self::new(model, cloud, selected)
    }

    /// Binds the splats of `cloud` flagged in `selected` (one flag per splat, cloud order) to
    /// `model`, the others staying at rest; `None` binds them all.
    pub fn new(
        model: &ReducedModel,
        cloud: &SplatCloud,
        selected: Option<&[bool]>,
    ) -> Result<Self> {
        let Some(sel) = selected else {
            return Ok(SceneBinding {
                body: SplatBinding::from_model(model, cloud)?,
                split: None,
                body_out: DeformedSplats::default(),
            });
        };
        check_selection(sel, cloud.len())?;
        let mut body_of = vec![STATIC; sel.len()];
        let mut centres = Vec::new();
        for (i, _) in sel.iter().enumerate().filter(|(_, s)| **s) {
            body_of[i] = centres.len() as u32;
            centres.push(cloud.position[i]);
        }
        Ok(SceneBinding {
            body: SplatBinding::new(&model.ips.position, &centres)?,
            split: Some(Split {
                body_of,
                rest: cloud.position.clone(),
            }),
            body_out: DeformedSplats::default(),
        })
    }

    /// The binding of the body's splats (its [`SplatBinding::ips`] are the IPs to deform).
    pub fn body(&self) -> &SplatBinding {
        &self.body
    }

    /// Splats of the whole scene.
    pub fn len(&self) -> usize {
        self.split
            .as_ref()
            .map_or(self.body.len(), |s| s.rest.len())
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Splats that stay at rest (0 without a selection).
    pub fn background_len(&self) -> usize {
        self.len() - self.body.len()
    }

    /// Deforms the body's IPs for `state` and writes every splat of the scene into `out`
    /// (body moved, background at rest; `out` reuses its buffers).
    pub fn deform(
        &mut self,
        deformer: &Deformer,
        state: &State,
        out: &mut DeformedSplats,
    ) -> Result<()> {
        if self.split.is_none() {
            return self.body.deform(deformer, state, out);
        }
        self.body.deform(deformer, state, &mut self.body_out)?;
        self.scatter(out);
        Ok(())
    }

    /// Like [`SceneBinding::deform`] from the deformed bound IPs (`ips[slot]`, see
    /// [`SplatBinding::ips`]).
    pub fn apply(&mut self, ips: &[DeformedIp], out: &mut DeformedSplats) {
        if self.split.is_none() {
            return self.body.apply(ips, out);
        }
        self.body.apply(ips, &mut self.body_out);
        self.scatter(out);
    }

    /// Every splat into `out`: the body's from `body_out`, the background's at rest.
    fn scatter(&self, out: &mut DeformedSplats) {
        let Some(split) = &self.split else {
            return;
        };
        let n = split.rest.len();
        out.position.resize(n, [0.0; 3]);
        out.f.resize(n, IDENTITY);
        let body = &self.body_out;
        out.position
            .par_chunks_mut(CHUNK)
            .zip(out.f.par_chunks_mut(CHUNK))
            .enumerate()
            .for_each(|(c, (pos, f))| {
                for (j, (p, fo)) in pos.iter_mut().zip(f).enumerate() {
                    let i = c * CHUNK + j;
                    match split.body_of[i] {
                        STATIC => (*p, *fo) = (split.rest[i], IDENTITY),
                        b => (*p, *fo) = (body.position[b as usize], body.f[b as usize]),
                    }
                }
            });
    }
}

/// Errors unless `selected` has one flag per splat of a scene of `splats` and selects one at
/// least.
pub fn check_selection(selected: &[bool], splats: usize) -> Result<()> {
    if selected.len() != splats {
        return Err(Error::Other(format!(
            "capture/selected_splats has {} flags, the scene has {splats} splats",
            selected.len()
        )));
    }
    if !selected.contains(&true) {
        return Err(Error::Other(
            "capture/selected_splats selects none of the scene's splats".into(),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::gaussians::{SH_C0, SH_REST, Splat};
    use crate::model::testing::synthetic;

    fn cloud(n: usize) -> SplatCloud {
        let splats: Vec<Splat> = (0..n)
            .map(|i| Splat {
                position: [i as f64 / n as f64, 0.5, 0.25 + 0.5 * (i % 2) as f64],
                log_scale: [0.01f64.ln(); 3],
                rotation: [1.0, 0.0, 0.0, 0.0],
                opacity_logit: 0.0,
                f_dc: [0.5 / SH_C0; 3],
                sh_degree: 0,
                sh_rest: [[0.0; 3]; SH_REST],
            })
            .collect();
        SplatCloud::new(&splats).unwrap()
    }

    #[test]
    fn the_selection_moves_and_the_background_stays() {
        let model = synthetic(40, 8, 3);
        let cloud = cloud(9000);
        let sel: Vec<bool> = (0..cloud.len()).map(|i| i % 3 == 0).collect();
        let mut b = SceneBinding::new(&model, &cloud, Some(&sel)).unwrap();
        assert_eq!((b.len(), b.background_len()), (9000, 6000));
        let t = [0.1, -0.2, 0.05];
        let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let ips: Vec<DeformedIp> = b
            .body()
            .ips
            .iter()
            .map(|&k| {
                let p = model.ips.position[k as usize];
                DeformedIp::new(
                    std::array::from_fn(|a| p[a] + t[a]),
                    p,
                    &eye,
                    &[[[0.0; 3]; 3]; 3],
                )
            })
            .collect();
        let mut out = DeformedSplats::default();
        b.apply(&ips, &mut out);
        assert_eq!(out.position.len(), cloud.len());
        for (i, (p, f)) in out.position.iter().zip(&out.f).enumerate() {
            let r = cloud.position[i];
            if sel[i] {
                (0..3).for_each(|a| assert!((p[a] - r[a] - t[a] as f32).abs() < 1e-5));
            } else {
                assert_eq!((*p, *f), (r, IDENTITY), "splat {i}");
            }
        }
    }

    #[test]
    fn a_selection_of_the_wrong_length_names_both_counts() {
        let model = synthetic(10, 8, 1);
        let cloud = cloud(5);
        let e = SceneBinding::new(&model, &cloud, Some(&[true; 4])).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains('4') && msg.contains('5'), "{msg}");
        assert!(SceneBinding::new(&model, &cloud, Some(&[false; 5])).is_err());
        let all = SceneBinding::new(&model, &cloud, None).unwrap();
        assert_eq!((all.len(), all.background_len()), (5, 0));
    }
}
