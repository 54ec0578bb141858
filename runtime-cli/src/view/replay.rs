//! The headless replay: a recorded list of mouse and key events played against the viewer at a
//! fixed frame rate, the simulation in lockstep with the frames, every frame kept.
//!
//! # Events file
//! `{"events": [{"t": s, "type": "down"|"move"|"up", "x": u, "y": v} | {"t": s, "type": "key",
//! "key": "g"}, ...], "duration": s}` with `u, v` in [0, 1] on the displayed image ((0, 0) top
//! left), times in seconds from the start. Frame k is at `t = k / fps` for `t ≤ duration`;
//! before it, every event up to its time is applied with the simulation stepped to the
//! event's own time.

use std::path::Path;

use pienerf_runtime::Error;
use pienerf_runtime::render::Image;

use super::viewer::{FrameInfo, Input, Key, Viewer};

/// Longest accepted replay, s.
pub const MAX_DURATION_S: f64 = 600.0;

/// One timed event.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Event {
    /// Time from the start, s.
    pub t: f64,
    /// The action, positions as fractions of the image.
    pub action: Action,
}

/// An event's action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action {
    Down(f64, f64),
    Move(f64, f64),
    Up(f64, f64),
    Key(Key),
}

/// A parsed events file: events sorted by time (stable), and the duration, s.
#[derive(Clone, Debug, PartialEq)]
pub struct Script {
    pub events: Vec<Event>,
    pub duration: f64,
}

/// Reads an events file (see the module documentation).
pub fn read(path: &Path) -> Result<Script, Error> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse(&text).map_err(|r| Error::invalid(path, r))
}

/// Parses the events file's text.
pub fn parse(text: &str) -> Result<Script, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("JSON: {e}"))?;
    let duration = v["duration"]
        .as_f64()
        .filter(|d| d.is_finite() && *d >= 0.0 && *d <= MAX_DURATION_S)
        .ok_or_else(|| format!("duration must be a number of seconds in [0, {MAX_DURATION_S}]"))?;
    let list = v["events"]
        .as_array()
        .ok_or_else(|| "events must be an array".to_string())?;
    let mut events = list
        .iter()
        .enumerate()
        .map(|(i, e)| event(e).map_err(|r| format!("events[{i}]: {r}")))
        .collect::<Result<Vec<_>, _>>()?;
    events.sort_by(|a, b| a.t.total_cmp(&b.t));
    Ok(Script { events, duration })
}

fn event(e: &serde_json::Value) -> Result<Event, String> {
    let t = e["t"]
        .as_f64()
        .filter(|t| t.is_finite() && *t >= 0.0)
        .ok_or("t must be a non-negative number")?;
    let kind = e["type"].as_str().ok_or("type must be a string")?;
    let coord = |name: &str| {
        e[name]
            .as_f64()
            .filter(|u| (0.0..=1.0).contains(u))
            .ok_or(format!("{name} must be a number in [0, 1]"))
    };
    let action = match kind {
        "down" => Action::Down(coord("x")?, coord("y")?),
        "move" => Action::Move(coord("x")?, coord("y")?),
        "up" => Action::Up(coord("x")?, coord("y")?),
        "key" => {
            let name = e["key"].as_str().ok_or("key must be a string")?;
            Action::Key(Key::from_name(name).ok_or(format!(
                "unknown key {name:?} (space, g, r, w, h, q, escape)"
            ))?)
        }
        other => return Err(format!("unknown type {other:?} (down, move, up, key)")),
    };
    Ok(Event { t, action })
}

/// One replayed frame: the picture and what the viewer reported.
pub struct Frame {
    pub image: Image,
    pub info: FrameInfo,
}

/// Plays `script` at `fps` frames per second and returns every frame.
pub fn play(viewer: &mut Viewer, script: &Script, fps: f64) -> Result<Vec<Frame>, Error> {
    let count = (script.duration * fps + 1e-9).floor() as usize + 1;
    let (w, h) = {
        let fb = viewer.framebuffer();
        (fb.width as f64, fb.height as f64)
    };
    let mut next = 0;
    let mut frames = Vec::with_capacity(count);
    for k in 0..count {
        let t = k as f64 / fps;
        while let Some(e) = script.events.get(next).filter(|e| e.t <= t) {
            viewer.sim().advance_to(e.t);
            viewer.input(match e.action {
                Action::Down(u, v) => Input::Down(u * w, v * h),
                Action::Move(u, v) => Input::Move(u * w, v * h),
                Action::Up(u, v) => Input::Up(u * w, v * h),
                Action::Key(k) => Input::Key(k),
            });
            next += 1;
        }
        viewer.sim().advance_to(t);
        viewer.frame()?;
        frames.push(Frame {
            image: viewer.framebuffer().to_image(),
            info: viewer.info().clone(),
        });
        if viewer.quit_requested() {
            break;
        }
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_parse_sorted_and_bad_ones_are_named() {
        let s = parse(
            r#"{"events": [{"t": 0.5, "type": "up", "x": 0.5, "y": 0.2},
                {"t": 0.1, "type": "down", "x": 0.5, "y": 0.6},
                {"t": 0.2, "type": "key", "key": "g"}], "duration": 1}"#,
        )
        .unwrap();
        assert_eq!(s.duration, 1.0);
        let times: Vec<f64> = s.events.iter().map(|e| e.t).collect();
        assert_eq!(times, [0.1, 0.2, 0.5]);
        assert_eq!(s.events[0].action, Action::Down(0.5, 0.6));
        assert_eq!(s.events[1].action, Action::Key(Key::Gravity));
        let bad = parse(r#"{"events": [{"t": 0, "type": "down", "x": 2, "y": 0}], "duration": 1}"#);
        assert!(bad.unwrap_err().contains("events[0]: x"));
        assert!(parse(r#"{"events": [], "duration": -1}"#).is_err());
        assert!(
            parse(r#"{"events": [{"t": 0, "type": "key", "key": "z"}], "duration": 1}"#).is_err()
        );
    }
}
