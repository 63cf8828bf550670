//! Helpers shared by the integration tests (each test crate uses some).
#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

use dilatant::case::Case;
use dilatant::simulation::{Outcome, Silent, Simulation};

/// Runs the paper's reference case with `sets` overrides to its end;
/// panics if it stops early.
pub fn run(sets: &[&str]) -> (Simulation, Outcome) {
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let case = Case::parse("", "test", "test", &sets).expect("valid case");
    let sim = Simulation::new(case);
    let out = sim.run(&mut Silent).expect("runs");
    assert!(out.stopped.is_none(), "stopped: {:?}", out.stopped);
    (sim, out)
}

/// Runs the binary with `args` in `dir`: (exit code, stdout, stderr).
pub fn dilatant(args: &[&str], dir: &Path) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_dilatant"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The path of a shipped case file, `cases/<name>`.
pub fn case_path(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("cases")
        .join(name)
        .display()
        .to_string()
}

/// Asserts that `path` is a well-formed figure: a PNG that decodes to a
/// non-blank image, or an SVG that parses and draws lines.
pub fn assert_figure_file(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    match path.extension().and_then(|e| e.to_str()) {
        Some("png") => {
            let decoder = png::Decoder::new(bytes.as_slice());
            let mut reader = decoder
                .read_info()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            let mut buf = vec![0; reader.output_buffer_size()];
            let info = reader
                .next_frame(&mut buf)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(
                info.width >= 400 && info.height >= 300,
                "{}",
                path.display()
            );
            let data = &buf[..info.buffer_size()];
            assert!(
                data.iter().any(|&b| b != data[0]),
                "{}: a blank image",
                path.display()
            );
        }
        Some("svg") => {
            let text = String::from_utf8(bytes).unwrap();
            let doc = roxmltree::Document::parse(&text)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(doc.root_element().tag_name().name(), "svg");
            let lines = doc
                .descendants()
                .filter(|n| matches!(n.tag_name().name(), "polyline" | "path" | "line"))
                .count();
            assert!(lines > 10, "{}: {lines} line elements", path.display());
        }
        _ => panic!("{}: not a figure", path.display()),
    }
}
