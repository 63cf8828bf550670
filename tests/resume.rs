//! Checkpoints and resume: an interrupted and resumed run writes the same
//! bytes as an uninterrupted one.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};
use std::time::Duration;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dilatant"))
}

fn case_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/fig2_phi0_0.562.toml")
}

const SETS: [&str; 6] = [
    "--set",
    "time.end=40",
    "--set",
    "time.checkpoint_interval=3",
    "--set",
    "time.profiles=[0.5, 5.0, 20.0]",
];

fn run_to_end(dir: &Path, out: &str, sets: &[&str]) {
    let status = bin()
        .arg("run")
        .arg(case_path())
        .args(["--out", out, "--quiet"])
        .args(sets)
        .current_dir(dir)
        .status()
        .unwrap();
    assert!(status.success());
}

/// Starts a run and sends `signal` once it has written its first checkpoint.
fn run_and_signal(dir: &Path, out: &str, signal: &str, sets: &[&str]) -> ExitStatus {
    let mut child = bin()
        .arg("run")
        .arg(case_path())
        .args(["--out", out, "--quiet"])
        .args(sets)
        .current_dir(dir)
        .spawn()
        .unwrap();
    let checkpoint = dir.join(out).join("checkpoint.json");
    for _ in 0..12000 {
        if checkpoint.exists() {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(checkpoint.exists(), "no checkpoint was written");
    Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    child.wait().unwrap()
}

fn resume(dir: &Path, out: &str) -> std::process::Output {
    bin()
        .args(["run", "--resume", out, "--quiet"])
        .current_dir(dir)
        .output()
        .unwrap()
}

fn read(path: PathBuf) -> Vec<u8> {
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn sigterm_then_resume_is_bit_identical_to_an_uninterrupted_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    run_to_end(d, "whole", &SETS);
    let status = run_and_signal(d, "split", "-TERM", &SETS);
    assert_eq!(status.code(), Some(130), "SIGTERM exit code");
    // A crash in the middle of the next checkpoint write leaves a temp file;
    // the previous checkpoint is still the one read.
    std::fs::write(
        d.join("split/.checkpoint.json.tmp999"),
        b"{\"version\": \"0.0.1\", \"ca",
    )
    .unwrap();
    let out = resume(d, "split");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for file in ["timeseries.csv", "profiles.csv", "case.resolved.toml"] {
        assert!(
            read(d.join("whole").join(file)) == read(d.join("split").join(file)),
            "{file} differs after resume"
        );
    }
    // A finished run keeps its final checkpoint, from which it can be
    // extended.
    let cp = std::fs::read_to_string(d.join("split/checkpoint.json")).unwrap();
    assert!(cp.contains("\"finished\":true"), "not a final checkpoint");
}

#[test]
fn an_interrupted_settling_stage_resumes_bit_identically() {
    let sets = [
        "--set",
        "bed.init=settle",
        "--set",
        "bed.settle_time=30",
        "--set",
        "mesh.cells_y=125",
        "--set",
        "time.end=2",
        "--set",
        "time.profiles=[1.0]",
        "--set",
        "time.checkpoint_interval=2",
    ];
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    run_to_end(d, "whole", &sets);
    let status = run_and_signal(d, "split", "-TERM", &sets);
    assert_eq!(status.code(), Some(130), "SIGTERM exit code");
    let cp = std::fs::read_to_string(d.join("split/checkpoint.json")).unwrap();
    assert!(
        cp.contains("\"stage\":\"Settling\""),
        "not a settling checkpoint"
    );
    let out = resume(d, "split");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for file in ["timeseries.csv", "profiles.csv"] {
        assert!(
            read(d.join("whole").join(file)) == read(d.join("split").join(file)),
            "{file} differs after resume"
        );
    }
}

#[test]
fn a_checkpoint_of_another_case_or_version_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let status = run_and_signal(d, "run", "-INT", &SETS);
    assert_eq!(status.code(), Some(130));
    // Another case given with --resume.
    let other = d.join("other.toml");
    std::fs::write(&other, "[physics]\nslope_deg = 28\n").unwrap();
    let out = bin()
        .arg("run")
        .arg(&other)
        .args(["--resume", "run", "--quiet"])
        .current_dir(d)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("different case"));
    // Another version.
    let path = d.join("run/checkpoint.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut cp: serde_json::Value = serde_json::from_str(&text).unwrap();
    let version = cp["version"].as_str().unwrap().to_string();
    assert!(version.starts_with(env!("CARGO_PKG_VERSION")), "{version}");
    cp["version"] = "0.0.0-old".into();
    std::fs::write(&path, cp.to_string()).unwrap();
    let out = resume(d, "run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("0.0.0-old"));
    // A corrupt checkpoint.
    std::fs::write(&path, "{ not json").unwrap();
    let out = resume(d, "run");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a valid checkpoint"));
}

#[test]
fn run_refuses_to_overwrite_another_case_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let short = [
        "--set",
        "time.end=0.5",
        "--set",
        "time.profiles=[]",
        "--quiet",
        "--out",
        "out",
    ];
    let first = bin()
        .arg("run")
        .arg(case_path())
        .args(short)
        .current_dir(d)
        .status()
        .unwrap();
    assert!(first.success());
    let before = read(d.join("out/summary.json"));
    let other = bin()
        .arg("run")
        .arg(case_path())
        .args(short)
        .args(["--set", "physics.slope_deg=28"])
        .current_dir(d)
        .output()
        .unwrap();
    assert_eq!(other.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&other.stderr).contains("--force"));
    assert_eq!(
        read(d.join("out/summary.json")),
        before,
        "results were touched"
    );
    let forced = bin()
        .arg("run")
        .arg(case_path())
        .args(short)
        .args(["--set", "physics.slope_deg=28", "--force"])
        .current_dir(d)
        .status()
        .unwrap();
    assert!(forced.success());
}

#[test]
fn an_unwritable_output_directory_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    std::fs::write(d.join("file"), "not a directory").unwrap();
    let out = bin()
        .arg("run")
        .arg(case_path())
        .args(["--out", "file/out", "--quiet"])
        .current_dir(d)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    // An I/O failure, not bad input (2) or a failed run (1).
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    assert!(
        stderr.contains("file/out") && !stderr.contains("panicked"),
        "{stderr}"
    );
}

/// A box run extended from a finished leg writes what a run straight to the
/// end writes, with every linear solver: the checkpoint keeps the sparse
/// pattern (on which every LU's ordering and rounding depend) and the
/// lagged factors of `solver.linear = "krylov"`.
#[test]
fn a_box_resumes_bit_identically_with_every_linear_solver() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let case = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/hele-shaw/hele-shaw_quick.toml");
    let run = |out: &str, end: &str, method: &str| {
        let output = bin()
            .arg("run")
            .arg(&case)
            .args(["--out", out, "--quiet"])
            .args(["--set", "mesh.cells_x=6", "--set", "mesh.cells_y=27"])
            .args([
                "--set",
                "time.field_interval=1",
                "--set",
                "time.checkpoint_interval=1",
            ])
            .args(["--set", &format!("solver.linear={method}")])
            .args(["--set", &format!("time.end={end}")])
            .current_dir(d)
            .output()
            .unwrap();
        succeeded(&output, out);
    };
    for method in ["columns", "direct", "krylov"] {
        let (straight, split) = (format!("straight_{method}"), format!("split_{method}"));
        run(&straight, "4", method);
        run(&split, "2", method);
        let output = bin()
            .args(["run", "--resume", &split, "--quiet", "--set", "time.end=4"])
            .current_dir(d)
            .output()
            .unwrap();
        succeeded(&output, &split);
        let mut files: Vec<String> = ["timeseries.csv", "slope.csv", "fronts.csv", "fields.pvd"]
            .map(String::from)
            .to_vec();
        for entry in std::fs::read_dir(d.join(&straight).join("fields")).unwrap() {
            let name = entry.unwrap().file_name().into_string().unwrap();
            files.push(format!("fields/{name}"));
        }
        assert!(files.len() > 6, "{method}: too few field files: {files:?}");
        for file in &files {
            assert!(
                read(d.join(&straight).join(file)) == read(d.join(&split).join(file)),
                "{method}: {file} differs after resume"
            );
        }
    }
}

fn succeeded(output: &std::process::Output, what: &str) {
    assert!(
        output.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}
