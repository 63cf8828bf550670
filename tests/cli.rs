//! The command line end to end: outputs, their columns, failures, signals.

mod common;

use std::path::Path;
use std::process::Command;

use common::{case_path, dilatant};

fn header(path: &Path) -> Vec<String> {
    let mut r = csv::Reader::from_path(path).unwrap();
    r.headers().unwrap().iter().map(String::from).collect()
}

/// Starts a run of the loose case into `dir/out` that lasts long enough to
/// be interrupted, and waits until it is under way (its resolved case is
/// written first).
fn start_long_run(dir: &Path) -> std::process::Child {
    let child = Command::new(env!("CARGO_BIN_EXE_dilatant"))
        .args([
            "run",
            &case_path("fig2_phi0_0.562.toml"),
            "--out",
            "out",
            "--quiet",
            "--set",
            "time.end=100000",
        ])
        .current_dir(dir)
        .spawn()
        .unwrap();
    let resolved = dir.join("out/case.resolved.toml");
    for _ in 0..500 {
        if resolved.exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child
}

#[test]
fn run_writes_every_output_and_every_column_is_documented() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.562.toml");
    let (code, _, stderr) = dilatant(
        &[
            "run",
            &case,
            "--out",
            "out",
            "--quiet",
            "--set",
            "time.end=1",
            "--set",
            "closures=paper",
            "--set",
            "time.profiles=[0.5]",
        ],
        dir.path(),
    );
    assert_eq!(code, 0, "{stderr}");
    let out = dir.path().join("out");
    let ts = header(&out.join("timeseries.csv"));
    for c in
        "t,t_star,u_surf,u_surf_star,p_bottom,p_bottom_star,h_bed,phi_mean,iv_mean,grain_volume"
            .split(',')
    {
        assert!(ts.iter().any(|h| h == c), "timeseries lacks {c}");
    }
    let pr = header(&out.join("profiles.csv"));
    for c in "t,t_star,y,phi,phi_pl,us_x,us_y,uf_x,uf_y,p,p_particle,p_contact,p_shear,iv,delta"
        .split(',')
    {
        assert!(pr.iter().any(|h| h == c), "profiles lack {c}");
    }
    // Profiles at t = 0, 0.5 s and at the end, 250 rows each.
    let rows = csv::Reader::from_path(out.join("profiles.csv"))
        .unwrap()
        .records()
        .count();
    assert_eq!(rows, 3 * 250);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    for k in [
        "u_surf_final",
        "u_surf_star_final",
        "p_bottom_min",
        "p_bottom_max",
        "phi0",
        "h0",
        "phi_pl0",
        "grain_volume_initial",
        "grain_volume_final",
        "steps",
        "wall_seconds",
    ] {
        assert!(summary[k].is_number(), "summary lacks {k}");
    }
    assert_eq!(summary["status"], "finished");
    // Every column and summary key is documented in docs/OUTPUTS.md.
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/OUTPUTS.md"))
            .unwrap();
    for file in ["timeseries.csv", "profiles.csv"] {
        for column in header(&out.join(file)) {
            assert!(
                doc.contains(&format!("| `{column}` |")),
                "{file}: column `{column}` is not in docs/OUTPUTS.md"
            );
        }
    }
    for key in summary.as_object().unwrap().keys() {
        assert!(
            doc.contains(&format!("`{key}`")),
            "summary.json: `{key}` is not in docs/OUTPUTS.md"
        );
    }
    // The resolved case is a valid case that reproduces the run's settings.
    let resolved = std::fs::read_to_string(out.join("case.resolved.toml")).unwrap();
    assert!(resolved.contains("closures = \"paper\""));
    let (code, _, stderr) = dilatant(&["check", "out/case.resolved.toml"], dir.path());
    assert_eq!(code, 0, "{stderr}");
}

#[test]
fn a_failing_run_names_field_cell_and_time_and_leaves_a_state_dump() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.592.toml");
    // Two Newton iterations and a 1 ms floor on the step cannot follow the
    // pore-pressure jump at the tilt.
    let (code, _, stderr) = dilatant(
        &[
            "run",
            &case,
            "--out",
            "out",
            "--quiet",
            "--set",
            "solver.newton_max_iter=2",
            "--set",
            "solver.dt_min=1e-3",
            "--set",
            "solver.dt_initial=1e-3",
        ],
        dir.path(),
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains("t = "), "{stderr}");
    assert!(stderr.contains("in cell (0, "), "{stderr}");
    assert!(stderr.contains("failure_state.csv"), "{stderr}");
    let dump = dir.path().join("out/failure_state.csv");
    let rows = csv::Reader::from_path(&dump).unwrap().records().count();
    assert_eq!(rows, 250);
    let summary = std::fs::read_to_string(dir.path().join("out/summary.json")).unwrap();
    assert!(summary.contains("\"status\": \"failed\""));
}

#[test]
fn sigint_stops_the_run_and_writes_what_it_has() {
    let dir = tempfile::tempdir().unwrap();
    // A long run, so that it is still going when interrupted (the 600 s
    // case itself can finish within the wait on a fast machine).
    let mut child = start_long_run(dir.path());
    std::thread::sleep(std::time::Duration::from_millis(1500));
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    assert_eq!(status.code(), Some(130));
    let summary = std::fs::read_to_string(dir.path().join("out/summary.json")).unwrap();
    assert!(summary.contains("\"status\": \"interrupted\""));
    assert!(
        csv::Reader::from_path(dir.path().join("out/timeseries.csv"))
            .unwrap()
            .records()
            .count()
            > 1
    );
}

#[test]
fn check_reports_the_plastic_fraction() {
    let dir = tempfile::tempdir().unwrap();
    let (code, stdout, _) = dilatant(&["check", &case_path("fig2_phi0_0.592.toml")], dir.path());
    assert_eq!(code, 0);
    assert!(
        stdout.contains("ok") && stdout.contains("φ_pl,0 = 0.57"),
        "{stdout}"
    );
}

/// Every shipped case runs when shortened; its profile times after the new
/// end are dropped with one warning.
#[test]
fn every_shipped_case_runs_with_a_shorter_end() {
    let cases = Path::new(env!("CARGO_MANIFEST_DIR")).join("cases");
    let mut ran = 0;
    for entry in std::fs::read_dir(&cases).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "toml") {
            continue;
        }
        let dir = tempfile::tempdir().unwrap();
        let (code, _, stderr) = dilatant(
            &[
                "run",
                &path.display().to_string(),
                "--out",
                "out",
                "--set",
                "time.end=100",
            ],
            dir.path(),
        );
        assert_eq!(code, 0, "{}: {stderr}", path.display());
        let warnings = stderr.matches("warning: time.profiles").count();
        assert!(warnings <= 1, "{}: {stderr}", path.display());
        let summary = std::fs::read_to_string(dir.path().join("out/summary.json")).unwrap();
        assert!(summary.contains("\"t_final\": 100.0"), "{summary}");
        ran += 1;
    }
    assert!(ran >= 4, "only {ran} cases");
}

/// A finished run extended to a later end writes what a run straight to
/// that end writes.
#[test]
fn an_extended_run_equals_a_straight_run() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let case = case_path("fig2_phi0_0.562.toml");
    let base = [
        "--quiet",
        "--set",
        "time.profiles=[1.0, 50.0, 100.0, 150.0]",
    ];
    let mut straight = vec!["run", &case, "--out", "straight", "--set", "time.end=200"];
    straight.extend(base);
    let (code, _, stderr) = dilatant(&straight, d);
    assert_eq!(code, 0, "{stderr}");
    let mut first = vec!["run", &case, "--out", "split", "--set", "time.end=100"];
    first.extend(base);
    let (code, _, stderr) = dilatant(&first, d);
    assert_eq!(code, 0, "{stderr}");
    // The wall time and its split: assembly, linear solves.
    let timing = |dir: &str| -> [f64; 3] {
        let s: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(d.join(dir).join("summary.json")).unwrap(),
        )
        .unwrap();
        ["wall_seconds", "assembly_seconds", "linear_seconds"].map(|k| s[k].as_f64().unwrap())
    };
    let first_leg = timing("split");
    // Resuming a finished run without a later end is refused.
    let (code, _, stderr) = dilatant(&["run", "--resume", "split", "--quiet"], d);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("time.end=T"), "{stderr}");
    // Other keys cannot change on a resume.
    let (code, _, stderr) = dilatant(
        &["run", "--resume", "split", "--set", "physics.slope_deg=28"],
        d,
    );
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("only time.end"), "{stderr}");
    let (code, _, stderr) = dilatant(
        &[
            "run",
            "--resume",
            "split",
            "--quiet",
            "--set",
            "time.end=200",
        ],
        d,
    );
    assert_eq!(code, 0, "{stderr}");
    for file in ["timeseries.csv", "profiles.csv", "case.resolved.toml"] {
        let a = std::fs::read(d.join("straight").join(file)).unwrap();
        let b = std::fs::read(d.join("split").join(file)).unwrap();
        assert!(a == b, "{file} of the extended run differs");
    }
    // Each covers both legs.
    let both = timing("split");
    for (k, name) in ["wall", "assembly", "linear"].iter().enumerate() {
        assert!(
            both[k] > first_leg[k] && first_leg[k] > 0.0,
            "{name} seconds: {} of both legs, {} of the first",
            both[k],
            first_leg[k]
        );
    }
    assert!(both[0] >= both[1] + both[2], "{both:?}");
}

/// A `--set` variant writes to its own directory, and its description
/// names the overrides instead of repeating the base case's text.
#[test]
fn variants_do_not_collide() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let case = case_path("fig2_phi0_0.592.toml");
    let short = ["--quiet", "--set", "time.end=0.5"];
    let mut plain = vec!["run", case.as_str()];
    plain.extend(short);
    let mut steep = plain.clone();
    steep.extend(["--set", "physics.slope_deg=28"]);
    for args in [&plain, &steep, &plain] {
        let (code, _, stderr) = dilatant(args, d);
        assert_eq!(code, 0, "{args:?}: {stderr}");
    }
    let runs: Vec<String> = std::fs::read_dir(d.join("runs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(runs.len(), 2, "{runs:?}");
    let variant = d.join("runs/fig2_phi0_0.592@end=0.5@slope_deg=28");
    let resolved = std::fs::read_to_string(variant.join("case.resolved.toml")).unwrap();
    assert!(
        resolved.contains(
            "description = \"variant of fig2_phi0_0.592: time.end=0.5, physics.slope_deg=28\""
        ),
        "{resolved}"
    );
    assert!(resolved.contains("slope_deg = 28.0"));
}

/// A case name cannot make a run write outside its runs directory.
#[test]
fn no_case_name_writes_outside_the_runs_directory() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("a/b/c");
    std::fs::create_dir_all(&work).unwrap();
    for name in [
        "../../../x",
        "..",
        "a/b",
        "a\\\\b",
        "/tmp/dilatant-escape",
        "",
    ] {
        std::fs::write(work.join("case.toml"), format!("name = \"{name}\"\n")).unwrap();
        let (code, _, stderr) = dilatant(&["run", "case.toml", "--quiet"], &work);
        assert_eq!(code, 2, "{name}: {stderr}");
        assert!(stderr.contains("`name`"), "{name}: {stderr}");
    }
    // Nothing was written anywhere but the case file.
    let mut written = Vec::new();
    let mut stack = vec![dir.path().to_path_buf()];
    while let Some(p) = stack.pop() {
        for e in std::fs::read_dir(&p).unwrap() {
            let path = e.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                written.push(path);
            }
        }
    }
    assert_eq!(written, [work.join("case.toml")]);
    assert!(!Path::new("/tmp/dilatant-escape").exists());
}

/// A second run into a directory that a run is writing to is refused, even
/// with --force.
#[test]
fn a_run_directory_is_locked_while_a_run_writes_to_it() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.562.toml");
    let mut child = start_long_run(dir.path());
    let (code, _, stderr) = dilatant(
        &[
            "run",
            &case,
            "--out",
            "out",
            "--quiet",
            "--force",
            "--set",
            "time.end=1",
        ],
        dir.path(),
    );
    let _ = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status();
    let _ = child.wait();
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("in use by another dilatant run"),
        "{stderr}"
    );
}

/// An error that an override causes in another key names the override.
#[test]
fn an_error_caused_by_an_override_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let (code, _, stderr) = dilatant(
        &[
            "check",
            &case_path("fig2_phi0_0.592.toml"),
            "--set",
            "mesh.height=0.3",
        ],
        dir.path(),
    );
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("`mesh.cells_y`") && stderr.contains("(with --set mesh.height=0.3)"),
        "{stderr}"
    );
}

/// `bench --case` benchmarks a given case (here the quick box, shortened)
/// and reports where the time went; a missing file is bad input.
#[test]
fn bench_takes_a_case_and_splits_the_time() {
    let dir = tempfile::tempdir().unwrap();
    let case = common::case_path("hele-shaw/hele-shaw_quick.toml");
    let (code, stdout, stderr) = dilatant(&["bench", "--case", &case, "--end", "0.2"], dir.path());
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("16 × 30 = 480 cells"), "{stdout}");
    assert!(stdout.contains("0.2 s avalanche"), "{stdout}");
    assert!(stdout.contains("time: assembly"), "{stdout}");
    assert!(stdout.contains("factorisations"), "{stdout}");
    let (code, _, stderr) = dilatant(&["bench", "--case", "nowhere.toml"], dir.path());
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("nowhere.toml"), "{stderr}");
    assert!(
        std::fs::read_dir(dir.path()).unwrap().next().is_none(),
        "bench wrote files"
    );
}

/// `compare` measures two runs' largest difference per column relative to
/// the reference's largest value, and `--within` turns it into a verdict.
#[test]
fn compare_reports_the_relative_difference_and_judges_it() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    std::fs::write(
        a.join("timeseries.csv"),
        "t,u_probe,p_probe\n0,0,-2\n1,1,-4\n",
    )
    .unwrap();
    // 1 % off in u_probe, 5 % in p_probe (0.2 of 4).
    std::fs::write(
        b.join("timeseries.csv"),
        "t,u_probe,p_probe\n0,0,-2.2\n1,1.01,-4\n",
    )
    .unwrap();
    let (a, b) = (a.to_str().unwrap(), b.to_str().unwrap());
    let (code, stdout, stderr) = dilatant(&["compare", a, b], dir.path());
    assert_eq!(code, 0, "{stderr}");
    assert!(
        stdout.contains("1.000%") && stdout.contains("5.000%"),
        "{stdout}"
    );
    let (code, stdout, _) = dilatant(&["compare", a, b, "--within", "2"], dir.path());
    assert_eq!(code, 1, "{stdout}");
    assert!(stdout.contains("not all within 2 %"), "{stdout}");
    let (code, _, _) = dilatant(
        &["compare", a, b, "--columns", "u_probe", "--within", "2"],
        dir.path(),
    );
    assert_eq!(code, 0);
    let (code, _, stderr) = dilatant(&["compare", a, b, "--columns", "h_bed"], dir.path());
    assert_eq!(code, 2);
    assert!(stderr.contains("h_bed"), "{stderr}");
}
