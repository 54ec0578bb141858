//! `pienerf-runtime info` and `pack` on both model forms, and their errors.

use std::process::Command;

use pienerf_runtime::model::testing::synthetic;
use pienerf_runtime::{model_h5, pack};

fn runtime(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_pienerf-runtime"))
        .args(args)
        .output()
        .expect("run pienerf-runtime")
}

#[test]
fn info_reads_both_forms_and_pack_converts() {
    let dir = tempfile::tempdir().unwrap();
    let h5 = dir.path().join("m.h5");
    let model = synthetic(25, 8, 9);
    model_h5::write_model(&h5, &model, None).unwrap();
    let pien = dir.path().join("m.pien");
    let o = runtime(&["pack", h5.to_str().unwrap(), "-o", pien.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(pack::read(&pien).unwrap(), model);
    let mut outs = Vec::new();
    for p in [&h5, &pien] {
        let o = runtime(&["info", p.to_str().unwrap(), "--json"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert_eq!(v["ips"], 25);
        assert_eq!(v["modes"], 8);
        outs.push(v);
    }
    assert_eq!(outs[0], outs[1]);
}

#[test]
fn info_rejects_a_corrupt_pack_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad.pien");
    std::fs::write(&p, b"PIENERF\0\x01\x00\x00\x00garbage").unwrap();
    let o = runtime(&["info", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("bad.pien"), "{err}");
}
