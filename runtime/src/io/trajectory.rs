//! Simulated trajectories: the state of a reduced model at a sequence of times.
//!
//! The HDF5 form (`TRAJ.h5`, written by `pienerf-runtime simulate`, read by `render`) is
//! documented in `docs/FORMAT.md`:
//!
//! | path | shape | meaning |
//! |---|---|---|
//! | `/` attrs `format` = `"pienerf-trajectory"`, `format_version`, `model`, `integrator`, `dt` | | identity |
//! | `/time` | [F] f64 | time of each frame, s |
//! | `/z` | [F, r] f64 | elastic modal coordinates (see [`crate::model::state`]) |
//! | `/frame/translation` | [F, 3] f64 | rigid frame: centre of mass, scene units |
//! | `/frame/rotation` | [F, 4] f64 | rigid frame: unit quaternion w, x, y, z |
//! | `/energy/kinetic`, `/energy/elastic` | [F] f64 | J |

use crate::model::state::State;

/// Name stored in the root `format` attribute.
pub const FORMAT_NAME: &str = "pienerf-trajectory";
/// The trajectory layout version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// A sequence of states with their times and energies.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Time of each frame, s. `[F]`.
    pub time: Vec<f64>,
    /// State of each frame. `[F]`, every `z` of the same length.
    pub states: Vec<State>,
    /// Kinetic energy (elastic and rigid), J. `[F]`.
    pub kinetic_energy: Vec<f64>,
    /// Elastic potential energy, J. `[F]`.
    pub elastic_energy: Vec<f64>,
    /// The model file the trajectory was simulated from.
    pub model: String,
    /// `newmark` or `euler`.
    pub integrator: String,
    /// Time step, s.
    pub dt: f64,
}

impl Trajectory {
    /// The first frame holding a non-finite value, and what it is (`time`, `z`,
    /// `translation`, `rotation`, `kinetic energy`, `elastic energy`); `None` when all are
    /// finite. Frames beyond the shortest array are not looked at.
    pub fn first_non_finite(&self) -> Option<(usize, &'static str)> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        (0..self.len()).find_map(|i| {
            let s = self.states.get(i)?;
            [
                ("time", finite(&self.time[i..=i])),
                ("z", finite(&s.z)),
                ("translation", finite(&s.frame.translation)),
                ("rotation", finite(&s.frame.rotation)),
                ("kinetic energy", finite(self.kinetic_energy.get(i..=i)?)),
                ("elastic energy", finite(self.elastic_energy.get(i..=i)?)),
            ]
            .into_iter()
            .find(|(_, ok)| !ok)
            .map(|(what, _)| (i, what))
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.time.len()
    }
    pub fn is_empty(&self) -> bool {
        self.time.is_empty()
    }
    /// Number of elastic coordinates per frame (0 for an empty trajectory).
    pub fn coordinates(&self) -> usize {
        self.states.first().map_or(0, |s| s.z.len())
    }
}

#[cfg(feature = "hdf5")]
mod io {
    use std::path::Path;

    use super::*;
    use crate::error::{Error, Result};
    use crate::io::h5::{self, h5err, read_array, write_array, write_scalar_attr, write_str_attr};
    use crate::model::state::RigidFrame;

    /// Writes `traj` to `path` atomically. A non-finite value anywhere (a blown-up
    /// simulation) is refused with [`Error::NonFinite`] before anything is written.
    pub fn write(path: &Path, traj: &Trajectory) -> Result<()> {
        let f = traj.len();
        let r = traj.coordinates();
        if traj.states.len() != f
            || traj.kinetic_energy.len() != f
            || traj.elastic_energy.len() != f
            || traj.states.iter().any(|s| s.z.len() != r)
        {
            return Err(Error::invalid(
                path,
                "trajectory arrays have unequal lengths",
            ));
        }
        if let Some((frame, what)) = traj.first_non_finite() {
            return Err(Error::NonFinite {
                path: path.into(),
                what,
                frame,
            });
        }
        if !traj.dt.is_finite() {
            return Err(Error::invalid(
                path,
                format!("time step {} is not finite", traj.dt),
            ));
        }
        h5::write_atomically(path, |file| {
            (|| -> h5::H5Result<()> {
                write_str_attr(file, "format", FORMAT_NAME)?;
                write_scalar_attr(file, "format_version", FORMAT_VERSION)?;
                write_str_attr(file, "model", &traj.model)?;
                write_str_attr(file, "integrator", &traj.integrator)?;
                write_scalar_attr(file, "dt", traj.dt)?;
                write_array(file, "time", &traj.time, &[f], "s", "time of each frame")?;
                let z: Vec<f64> = traj.states.iter().flat_map(|s| s.z.clone()).collect();
                write_array(file, "z", &z, &[f, r], "1", "elastic modal coordinates")?;
                let g = file.create_group("frame")?;
                let t: Vec<f64> = traj
                    .states
                    .iter()
                    .flat_map(|s| s.frame.translation)
                    .collect();
                write_array(
                    &g,
                    "translation",
                    &t,
                    &[f, 3],
                    "scene unit",
                    "centre of mass",
                )?;
                let q: Vec<f64> = traj.states.iter().flat_map(|s| s.frame.rotation).collect();
                write_array(
                    &g,
                    "rotation",
                    &q,
                    &[f, 4],
                    "1",
                    "unit quaternion w, x, y, z",
                )?;
                let e = file.create_group("energy")?;
                write_array(
                    &e,
                    "kinetic",
                    &traj.kinetic_energy,
                    &[f],
                    "J",
                    "kinetic energy",
                )?;
                write_array(
                    &e,
                    "elastic",
                    &traj.elastic_energy,
                    &[f],
                    "J",
                    "elastic energy",
                )?;
                Ok(())
            })()
            .map_err(h5err(path))
        })
    }

    /// Reads a trajectory written by [`write`].
    pub fn read(path: &Path) -> Result<Trajectory> {
        let file = h5::open_file(path)?;
        let root = h5::Group::root(&file);
        let file = &root;
        let format = h5::read_str_attr(file, "format").unwrap_or_default();
        if format != FORMAT_NAME {
            return Err(Error::format(
                path,
                format!("format attribute is {format:?}, expected {FORMAT_NAME:?}"),
            ));
        }
        let version: u32 = h5::read_scalar_attr(file, "format_version").map_err(h5err(path))?;
        if version != FORMAT_VERSION {
            return Err(Error::Version {
                path: path.into(),
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let (time, _) = read_array::<f64>(file, "time", &[None], path)?;
        let f = time.len();
        let (z, shape) = read_array::<f64>(file, "z", &[Some(f), None], path)?;
        let r = shape[1];
        let frame = file
            .group("frame")
            .map_err(|_| Error::format(path, "missing group /frame"))?;
        let (t, _) = read_array::<f64>(&frame, "translation", &[Some(f), Some(3)], path)?;
        let (q, _) = read_array::<f64>(&frame, "rotation", &[Some(f), Some(4)], path)?;
        let energy = file
            .group("energy")
            .map_err(|_| Error::format(path, "missing group /energy"))?;
        let (kinetic_energy, _) = read_array::<f64>(&energy, "kinetic", &[Some(f)], path)?;
        let (elastic_energy, _) = read_array::<f64>(&energy, "elastic", &[Some(f)], path)?;
        let all_finite = time
            .iter()
            .chain(&z)
            .chain(&t)
            .chain(&q)
            .all(|v| v.is_finite());
        if !all_finite {
            return Err(Error::invalid(path, "non-finite value in trajectory"));
        }
        let states = (0..f)
            .map(|i| State {
                z: z[i * r..(i + 1) * r].to_vec(),
                frame: RigidFrame {
                    translation: [t[3 * i], t[3 * i + 1], t[3 * i + 2]],
                    rotation: [q[4 * i], q[4 * i + 1], q[4 * i + 2], q[4 * i + 3]],
                },
            })
            .collect();
        Ok(Trajectory {
            time,
            states,
            kinetic_energy,
            elastic_energy,
            model: h5::read_str_attr(file, "model").unwrap_or_default(),
            integrator: h5::read_str_attr(file, "integrator").unwrap_or_default(),
            dt: h5::read_scalar_attr(file, "dt").map_err(h5err(path))?,
        })
    }
}

#[cfg(feature = "hdf5")]
pub use io::{read, write};

#[cfg(all(test, feature = "hdf5"))]
mod tests {
    use super::*;
    use crate::model::state::RigidFrame;

    #[test]
    fn hdf5_round_trip_is_exact_and_bad_files_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traj.h5");
        let states: Vec<State> = (0..4)
            .map(|i| State {
                z: vec![0.1 * i as f64, -0.5, 1e-7],
                frame: RigidFrame {
                    translation: [1.0, i as f64, 2.0],
                    rotation: [0.6, 0.8, 0.0, 0.0],
                },
            })
            .collect();
        let traj = Trajectory {
            time: vec![0.0, 0.01, 0.02, 0.03],
            states,
            kinetic_energy: vec![0.0, 1.0, 2.0, 3.0],
            elastic_energy: vec![0.5; 4],
            model: "m.h5".into(),
            integrator: "newmark".into(),
            dt: 0.01,
        };
        write(&path, &traj).unwrap();
        assert_eq!(read(&path).unwrap(), traj);
        let model = dir.path().join("model.h5");
        crate::io::model_h5::write_model(&model, &crate::model::testing::synthetic(5, 3, 1), None)
            .unwrap();
        let err = read(&model).unwrap_err().to_string();
        assert!(err.contains("pienerf-trajectory"), "{err}");
    }

    #[test]
    fn non_finite_frames_are_refused_and_nothing_is_written() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traj.h5");
        let frame = |z: f64| State {
            z: vec![z, 0.0],
            frame: RigidFrame::at_rest([0.0; 3]),
        };
        let good = Trajectory {
            time: vec![0.0, 0.1, 0.2],
            states: vec![frame(0.0), frame(0.5), frame(1.0)],
            kinetic_energy: vec![0.0; 3],
            elastic_energy: vec![0.0; 3],
            dt: 0.1,
            ..Default::default()
        };
        assert_eq!(good.first_non_finite(), None);
        type Spoil = fn(&mut Trajectory);
        let cases: [(&str, Spoil); 4] = [
            ("z", |t| t.states[2].z[1] = f64::NAN),
            ("rotation", |t| {
                t.states[2].frame.rotation[0] = f64::INFINITY
            }),
            ("time", |t| t.time[2] = f64::NAN),
            ("elastic energy", |t| {
                t.elastic_energy[2] = f64::NEG_INFINITY
            }),
        ];
        for (what, spoil) in cases {
            let mut bad = good.clone();
            spoil(&mut bad);
            assert_eq!(bad.first_non_finite(), Some((2, what)));
            let err = write(&path, &bad).unwrap_err();
            assert!(
                matches!(err, crate::Error::NonFinite { frame: 2, what: w, .. } if w == what),
                "{err}"
            );
            assert!(!path.exists(), "{what}: a file was written");
        }
        let leftovers = std::fs::read_dir(dir.path()).unwrap().count();
        assert_eq!(leftovers, 0);
    }
}
