//! The header matches the exported functions, and errors behave as documented.

use std::ffi::{CStr, CString};

use super::*;
use crate::io::pack;
use crate::model::testing::synthetic;

const HEADER: &str = include_str!("../../include/pienerf.h");
const SOURCE: &str = include_str!("mod.rs");

/// A C parameter or result type in the Rust spelling of this module.
fn rust_type(c: &str) -> String {
    let c = c.trim();
    let (base, array) = match c.find('[') {
        Some(i) => (&c[..i], true),
        None => (c, false),
    };
    let pointer = array || base.contains('*');
    let constant = base.contains("const");
    let words: Vec<&str> = base
        .split(|ch: char| ch == '*' || ch.is_whitespace())
        .filter(|w| !w.is_empty() && *w != "const")
        .collect();
    // The last word is the parameter name unless the type is alone (a result).
    let ty = if words.len() > 1 {
        words[words.len() - 2]
    } else {
        words[0]
    };
    let scalar = match ty {
        "double" => "f64",
        "int" => "c_int",
        "int64_t" => "i64",
        "size_t" => "usize",
        "char" => "c_char",
        "void" => "()",
        other => other,
    };
    if pointer {
        format!("*{} {scalar}", if constant { "const" } else { "mut" })
    } else {
        scalar.to_string()
    }
}

/// `(name, result, parameter types)` of every `pien_*` prototype of the header.
fn header_functions() -> Vec<(String, String, Vec<String>)> {
    HEADER
        .lines()
        .filter_map(|line| {
            let line = line.split("/*").next()?.trim();
            let open = line.find("pien_")?;
            let paren = line.find('(')?;
            if !line.ends_with(';') || paren < open {
                return None;
            }
            let name = line[open..paren].trim().to_string();
            let result = rust_type(&format!("{} x", &line[..open]));
            let inner = &line[paren + 1..line.rfind(')')?];
            let params = inner
                .split(',')
                .filter(|p| p.trim() != "void" && !p.trim().is_empty())
                .map(rust_type)
                .collect();
            Some((name, result, params))
        })
        .collect()
}

/// The same for every `extern "C" fn pien_*` of the module.
fn rust_functions() -> Vec<(String, String, Vec<String>)> {
    SOURCE
        .split("extern \"C\" fn ")
        .skip(1)
        .map(|rest| {
            let signature = &rest[..rest.find('{').expect("a body")];
            let paren = signature.find('(').unwrap();
            let close = signature.rfind(')').unwrap();
            let name = signature[..paren].trim().to_string();
            let params = signature[paren + 1..close]
                .split(',')
                .filter(|p| !p.trim().is_empty())
                .map(|p| p.split(':').nth(1).unwrap().trim().to_string())
                .collect();
            let result = signature[close + 1..]
                .trim()
                .strip_prefix("->")
                .map_or("()".to_string(), |r| r.trim().to_string());
            (name, result, params)
        })
        .collect()
}

#[test]
fn the_header_declares_exactly_the_exported_functions() {
    let mut header = header_functions();
    let mut rust = rust_functions();
    header.sort();
    rust.sort();
    assert!(rust.len() >= 12, "{rust:?}");
    assert_eq!(header, rust);
    for (name, value) in [
        ("PIEN_OK", PIEN_OK),
        ("PIEN_E_INVALID", PIEN_E_INVALID),
        ("PIEN_E_IO", PIEN_E_IO),
        ("PIEN_E_NUMERICAL", PIEN_E_NUMERICAL),
        ("PIEN_E_INTERNAL", PIEN_E_INTERNAL),
    ] {
        assert!(
            HEADER.contains(&format!("#define {name} {value}\n")),
            "{name} = {value}"
        );
    }
}

fn last_error() -> String {
    // SAFETY: never NULL, NUL-terminated.
    unsafe { CStr::from_ptr(pien_last_error()) }
        .to_string_lossy()
        .into_owned()
}

#[test]
fn errors_give_codes_null_and_a_message() {
    let missing = CString::new("/nonexistent/model.pien").unwrap();
    // SAFETY: valid arguments or NULL, as documented.
    unsafe {
        assert!(pien_model_load(missing.as_ptr()).is_null());
        assert!(
            last_error().contains("/nonexistent/model.pien"),
            "{}",
            last_error()
        );
        assert!(pien_model_load(std::ptr::null()).is_null());
        assert!(pien_sim_new(std::ptr::null(), 0.01).is_null());
        assert_eq!(pien_sim_step(std::ptr::null_mut(), 1), PIEN_E_INVALID);
        assert_eq!(pien_sim_ip_count(std::ptr::null()), 0);
        pien_model_free(std::ptr::null_mut());
        pien_sim_free(std::ptr::null_mut());
    }
}

#[test]
fn a_model_steps_through_the_c_functions_as_through_rust() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.pien");
    let mut model = synthetic(80, 10, 5);
    model.modes.gradient.iter_mut().for_each(|v| *v *= 0.1);
    model.modes.displacement.iter_mut().for_each(|v| *v *= 0.01);
    model.cubature.ip_index.clear();
    model.cubature.weight.clear();
    pack::write(&path, &model).unwrap();
    let c_path = CString::new(path.to_str().unwrap()).unwrap();
    let point = [0.5, 0.5, 0.5];
    let force = [0.0, 3.0, 0.0];
    // SAFETY: valid handles and buffers throughout.
    let from_c = unsafe {
        let m = pien_model_load(c_path.as_ptr());
        assert!(!m.is_null(), "{}", last_error());
        let s = pien_sim_new(m, 0.01);
        assert!(!s.is_null(), "{}", last_error());
        pien_model_free(m);
        assert_eq!(pien_sim_set_gravity(s, 0.0, -9.81, 0.0), PIEN_OK);
        assert_eq!(pien_sim_set_ground(s, -0.2), PIEN_OK);
        assert_eq!(
            pien_sim_apply_force(s, point.as_ptr(), force.as_ptr()),
            PIEN_OK
        );
        assert_eq!(pien_sim_step(s, 15), PIEN_OK);
        assert_eq!(pien_sim_set_gravity(s, f64::NAN, 0.0, 0.0), PIEN_E_INVALID);
        assert!(last_error().contains("not finite"), "{}", last_error());
        let n = pien_sim_ip_count(s);
        let mut xyz = vec![0.0; 3 * n];
        assert_eq!(
            pien_sim_ip_positions(s, xyz.as_mut_ptr(), n - 1),
            PIEN_E_INVALID
        );
        assert_eq!(pien_sim_ip_positions(s, xyz.as_mut_ptr(), n), PIEN_OK);
        assert!((pien_sim_time(s) - 0.15).abs() < 1e-12);
        pien_sim_free(s);
        xyz
    };
    let opts = SimulationOptions {
        dt: 0.01,
        ..SimulationOptions::default()
    };
    let mut sim = Simulator::new(Arc::new(model), opts).unwrap();
    sim.set_gravity([0.0, -9.81, 0.0]).unwrap();
    sim.set_ground(Some(-0.2)).unwrap();
    sim.apply_force_at(point, force).unwrap();
    for _ in 0..15 {
        sim.step();
    }
    let mut want = vec![[0.0; 3]; sim.ip_count()];
    sim.ip_positions(&mut want).unwrap();
    let want: Vec<f64> = want.into_iter().flatten().collect();
    assert_eq!(from_c, want);
}
