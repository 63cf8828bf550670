//! The command line end to end: outputs, their columns, failures, signals.

use std::path::Path;
use std::process::Command;

fn dilatant(args: &[&str], dir: &Path) -> (i32, String, String) {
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

fn header(path: &Path) -> Vec<String> {
    let mut r = csv::Reader::from_path(path).unwrap();
    r.headers().unwrap().iter().map(String::from).collect()
}

fn case_path(name: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("cases")
        .join(name)
        .display()
        .to_string()
}

#[test]
fn run_writes_every_output_with_the_documented_columns() {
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
    let case = case_path("fig2_phi0_0.562.toml");
    // A long run, so that it is still going when interrupted (the 600 s
    // case itself can finish within the wait on a fast machine).
    let mut child = Command::new(env!("CARGO_BIN_EXE_dilatant"))
        .args([
            "run",
            &case,
            "--out",
            "out",
            "--quiet",
            "--set",
            "time.end=100000",
        ])
        .current_dir(dir.path())
        .spawn()
        .unwrap();
    // Wait until the run is under way (the resolved case is written first).
    let resolved = dir.path().join("out/case.resolved.toml");
    for _ in 0..200 {
        if resolved.exists() {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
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
