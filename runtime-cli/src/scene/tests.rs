//! The parser on the shipped demo scenes and on small in-memory scenes.

use std::path::PathBuf;

use super::schema::SceneFile;
use super::*;

fn scenes_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../data/scenes")
}

#[test]
fn the_demo_scenes_parse_and_name_models_that_build_sh_makes() {
    let build = std::fs::read_to_string(scenes_dir().join("build.sh")).unwrap();
    let meshes = std::fs::read_to_string(scenes_dir().join("meshes.py")).unwrap();
    let mut count = 0;
    for entry in std::fs::read_dir(scenes_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("toml") {
            continue;
        }
        count += 1;
        let text = std::fs::read_to_string(&path).unwrap();
        let raw: SceneFile =
            toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {}", path.display(), e.message()));
        assert!(!raw.object.is_empty());
        assert_eq!(
            raw.camera.as_ref().unwrap().get_ref().view.len(),
            3,
            "three cameras"
        );
        for o in &raw.object {
            let o = o.get_ref();
            let model = o.model.get_ref();
            let stem = model
                .strip_prefix("models/")
                .and_then(|m| m.strip_suffix(".pien"))
                .unwrap_or_else(|| panic!("{model}: not a models/*.pien of build.sh"));
            // build.sh builds every mesh meshes.py writes, by stem.
            assert!(meshes.contains(&format!("\"{stem}.obj\"")), "{stem}.obj");
            assert!(build.contains(&format!("{stem}.obj")) || build.contains("for post in"));
            let radiance = o.radiance.as_ref().map(|r| r.get_ref().clone());
            assert_eq!(radiance, Some(format!("models/{stem}.ply")));
        }
    }
    assert_eq!(count, 3, "throw, cloth and stiff");
}

#[test]
fn interpolation_is_linear_between_keyframes_and_held_outside() {
    let g = SceneGrab {
        object: 0,
        point: [0.0; 3],
        start: 0.0,
        end: 1.0,
        keyframes: vec![(0.0, [0.0, 0.0, 0.0]), (1.0, [2.0, 0.0, -1.0])],
    };
    assert_eq!(g.target(-1.0), [0.0, 0.0, 0.0]);
    assert_eq!(g.target(0.25), [0.5, 0.0, -0.25]);
    assert_eq!(g.target(5.0), [2.0, 0.0, -1.0]);
}

#[test]
fn a_missing_file_and_bad_values_name_their_lines() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.toml");
    let cases = [
        (
            "[simulation]\ndt = 0.1\nsteps = 3\n[[object]]\nmodel = \"nope.pien\"\n",
            "s.toml:5: object[0].model: no such file 'nope.pien'",
        ),
        (
            "[simulation]\ndt = -0.1\nsteps = 3\n",
            "s.toml:2: simulation.dt: -0.1 is not a positive number",
        ),
        (
            "[simulation]\ndt = 0.1\nsteps = 3\nwind = 2\n",
            "s.toml:4: simulation.wind: unknown field `wind`",
        ),
    ];
    for (text, want) in cases {
        std::fs::write(&p, text).unwrap();
        let e = load(&p).err().expect("an error").to_string();
        assert!(e.contains(want), "{e:?} vs {want:?}");
        assert!(!e.contains('\n'));
    }
}
