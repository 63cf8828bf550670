//! Sweeps and the runner end to end: expansion and names, bad keys,
//! skip-if-unchanged, independence from --jobs, failing points, resuming an
//! interrupted set, and plotting runs and sweeps.

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use common::{case_path, dilatant};
use dilatant::runner::{Job, Status, run_all};
use dilatant::sweep::{Sweep, jobs, split_case};

/// Short runs: 125 cells, 5 s after the tilt.
const SHORT: [&str; 4] = ["--set", "mesh.cells_y=125", "--set", "time.end=5"];

fn sweep_args<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["sweep"];
    args.extend_from_slice(extra);
    args.extend_from_slice(&SHORT);
    args.push("--quiet");
    args
}

fn rows(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|x| x.unwrap().iter().map(String::from).collect())
        .collect();
    (header, rows)
}

/// Every file under `dir` (relative path → contents), JSON files without
/// their timing fields.
fn contents(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<PathBuf, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(root, &p, out);
                continue;
            }
            let mut bytes = std::fs::read(&p).unwrap();
            if p.extension().is_some_and(|x| x == "json") {
                let mut v: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
                strip_timing(&mut v);
                bytes = serde_json::to_vec(&v).unwrap();
            }
            out.insert(p.strip_prefix(root).unwrap().to_path_buf(), bytes);
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn strip_timing(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            for k in [
                "wall_seconds",
                "assembly_seconds",
                "linear_seconds",
                "factorisation_seconds",
                "work_seconds",
            ] {
                m.remove(k);
            }
            m.values_mut().for_each(strip_timing);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_timing),
        _ => {}
    }
}

#[test]
fn a_sweep_writes_a_directory_per_point_and_a_table_without_timings() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.562.toml");
    // Slopes 25 and 28 and two packings into `out`, with `extra` options.
    let two_by_two = |extra: &[&str], out: &str| {
        let mut args = vec![case.as_str(), "--vary", "physics.slope_deg=25,28"];
        args.extend(["--vary", "bed.phi0=0.562,0.57", "--out", out]);
        args.extend_from_slice(extra);
        let (code, _, stderr) = dilatant(&sweep_args(&args), dir.path());
        assert_eq!(code, 0, "{stderr}");
        rows(&dir.path().join(out).join("sweep.csv"))
    };
    let (header, table) = two_by_two(&[], "s");
    assert_eq!(
        &header[..5],
        [
            "point",
            "physics.slope_deg",
            "bed.phi0",
            "status",
            "message"
        ]
    );
    assert!(header.contains(&"u_surf_star_final".to_string()));
    assert!(header.contains(&"p_bottom_min".to_string()));
    assert!(!header.contains(&"wall_seconds".to_string()));
    let names: Vec<&str> = table.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(
        names,
        [
            "slope_deg=25@phi0=0.562",
            "slope_deg=25@phi0=0.57",
            "slope_deg=28@phi0=0.562",
            "slope_deg=28@phi0=0.57"
        ]
    );
    for r in &table {
        assert_eq!(r[3], "finished");
        let summary = dir.path().join("s").join(&r[0]).join("summary.json");
        let s: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap();
        let col = header.iter().position(|h| h == "phi0").unwrap();
        assert_eq!(r[col], s["phi0"].to_string(), "the table holds the summary");
    }
    // The case's φ0 is the point's.
    let resolved = std::fs::read_to_string(
        dir.path()
            .join("s/slope_deg=28@phi0=0.57/case.resolved.toml"),
    )
    .unwrap();
    assert!(resolved.contains("slope_deg = 28.0") && resolved.contains("phi0 = 0.57"));
    // Zip: the lists side by side.
    let (_, table) = two_by_two(&["--zip"], "z");
    let names: Vec<&str> = table.iter().map(|r| r[0].as_str()).collect();
    assert_eq!(names, ["slope_deg=25@phi0=0.562", "slope_deg=28@phi0=0.57"]);
}

#[test]
fn a_sweep_table_in_the_case_file_runs_and_run_points_to_sweep() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("k.toml");
    std::fs::write(
        &file,
        "name = \"k\"\n[bed]\nphi0 = 0.58\n[sweep]\n\"dilatancy.k1\" = [0.04, 4.0]\n",
    )
    .unwrap();
    let f = file.display().to_string();
    let (code, stdout, stderr) = dilatant(&sweep_args(&[&f]), dir.path());
    assert_eq!(code, 0, "{stdout}{stderr}");
    // The default directory: runs/<case name>.sweep.
    let (_, table) = rows(&dir.path().join("runs/k.sweep/sweep.csv"));
    assert_eq!(table.len(), 2);
    assert_eq!(table[0][0], "k1=0.04");
    let (code, _, stderr) = dilatant(&["run", &f], dir.path());
    assert_eq!(code, 2);
    assert!(stderr.contains("dilatant sweep"), "{stderr}");
}

#[test]
fn bad_sweep_keys_and_values_are_rejected_with_the_key_named_and_nothing_run() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.562.toml");
    for (vary, named) in [
        (vec!["physics.slop_deg=25,28"], "slop_deg"),
        (vec!["bed.phi0=0.56,0.7"], "bed.phi0"),
        (
            vec!["physics.slope_deg=25,28", "bed.phi0=0.56"],
            "one length",
        ),
        (vec!["physics.slope_deg"], "KEY=V1,V2"),
    ] {
        let mut args = vec![case.as_str(), "--out", "s", "--zip"];
        for v in &vary {
            args.extend(["--vary", v]);
        }
        let (code, _, stderr) = dilatant(&sweep_args(&args), dir.path());
        assert_eq!(code, 2, "{vary:?}: {stderr}");
        assert!(stderr.contains(named), "{vary:?}: {stderr}");
        assert!(
            !dir.path().join("s").exists(),
            "{vary:?}: nothing is written"
        );
    }
    // The point with the bad value is named.
    let (_, _, stderr) = dilatant(
        &sweep_args(&[&case, "--vary", "bed.phi0=0.56,0.7", "--out", "s"]),
        dir.path(),
    );
    assert!(stderr.contains("point phi0=0.7"), "{stderr}");
}

/// The jobs of a two-point sweep of the loose case into `out`.
fn two_points(out: &Path, extra: &[&str]) -> Vec<Job> {
    let text = std::fs::read_to_string(case_path("fig2_phi0_0.562.toml")).unwrap();
    let (base, _) = split_case(&text).unwrap();
    let sweep = Sweep::from_args(&["physics.slope_deg=25,28".into()], false).unwrap();
    let mut set: Vec<String> = vec!["mesh.cells_y=125".into(), "time.end=5".into()];
    set.extend(extra.iter().map(|s| s.to_string()));
    jobs(&base, "test", "loose", &sweep, &set, out)
        .unwrap()
        .into_iter()
        .map(|(_, j)| j)
        .collect()
}

fn statuses(jobs: &[Job], interrupt: &Arc<AtomicBool>) -> Vec<Status> {
    run_all(jobs, 2, interrupt, false)
        .into_iter()
        .map(|r| r.status)
        .collect()
}

#[test]
fn an_unchanged_point_is_not_run_again_a_changed_one_is() {
    let dir = tempfile::tempdir().unwrap();
    let none = Arc::new(AtomicBool::new(false));
    let jobs = two_points(dir.path(), &[]);
    assert_eq!(statuses(&jobs, &none), [Status::Finished, Status::Finished]);
    let before = contents(dir.path());
    assert_eq!(
        statuses(&jobs, &none),
        [Status::Unchanged, Status::Unchanged]
    );
    assert_eq!(
        contents(dir.path()),
        before,
        "an unchanged rerun writes nothing"
    );
    // Another build (its version names the crate version and the sources'
    // hash) reruns the point it wrote.
    let summary = jobs[1].dir.join("summary.json");
    let text = std::fs::read_to_string(&summary).unwrap();
    let version = dilatant::simulation::CHECKPOINT_VERSION;
    assert!(
        version.contains('+'),
        "{version}: crate version + source hash"
    );
    std::fs::write(&summary, text.replace(version, "0.0.1+0000000000000000")).unwrap();
    assert_eq!(
        statuses(&jobs, &none),
        [Status::Unchanged, Status::Finished]
    );
    // A changed value reruns every point.
    let changed = two_points(dir.path(), &["dilatancy.k1=3"]);
    assert_eq!(
        statuses(&changed, &none),
        [Status::Finished, Status::Finished]
    );
}

#[test]
fn jobs_1_and_jobs_2_write_identical_files() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.592.toml");
    for (jobs, out) in [("1", "a"), ("2", "b")] {
        let (code, _, stderr) = dilatant(
            &sweep_args(&[
                &case,
                "--vary",
                "physics.slope_deg=25,28,30",
                "--jobs",
                jobs,
                "--out",
                out,
            ]),
            dir.path(),
        );
        assert_eq!(code, 0, "{stderr}");
    }
    let (a, b) = (
        contents(&dir.path().join("a")),
        contents(&dir.path().join("b")),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert_eq!(a.len(), 3 * 6 + 1, "{:?}", a.keys());
    for (k, v) in &a {
        assert!(b[k] == *v, "{} differs between --jobs 1 and 2", k.display());
    }
}

#[test]
fn a_failing_point_does_not_stop_the_set_and_is_listed() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.592.toml");
    // A 1 ms floor on the step cannot follow the pore-pressure jump at the
    // tilt; the default floor can.
    let (code, _, stderr) = dilatant(
        &sweep_args(&[
            &case,
            "--vary",
            "solver.dt_min=1e-3,1e-9",
            "--set",
            "solver.dt_initial=1e-3",
            "--out",
            "s",
        ]),
        dir.path(),
    );
    assert_eq!(code, 1, "{stderr}");
    assert!(
        stderr.contains("run dt_min=1e-3 failed") && stderr.contains("time step fell below"),
        "{stderr}"
    );
    let (header, table) = rows(&dir.path().join("s/sweep.csv"));
    let status = header.iter().position(|h| h == "status").unwrap();
    assert_eq!(table[0][status], "failed");
    assert!(table[0][status + 1].contains("time step fell below"));
    assert_eq!(table[1][status], "finished");
}

#[test]
fn an_interrupted_set_resumes_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let reference = tempfile::tempdir().unwrap();
    // About a second each: still running when the set is interrupted.
    let long = ["time.end=600", "mesh.cells_y=250"];
    let none = Arc::new(AtomicBool::new(false));
    let straight = two_points(reference.path(), &long);
    assert_eq!(
        statuses(&straight, &none),
        [Status::Finished, Status::Finished]
    );
    let jobs = two_points(dir.path(), &long);
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let timer = std::thread::spawn(move || {
        std::thread::sleep(std::time::Duration::from_millis(150));
        flag.store(true, Ordering::Relaxed);
    });
    let first = statuses(&jobs, &stop);
    timer.join().unwrap();
    assert!(first.contains(&Status::Interrupted), "{first:?}");
    let second = statuses(&jobs, &none);
    for (a, b) in first.iter().zip(&second) {
        match a {
            Status::Interrupted => assert_eq!(*b, Status::Finished),
            Status::Finished => assert_eq!(*b, Status::Unchanged),
            other => panic!("{other:?}"),
        }
    }
    assert_eq!(
        contents(dir.path()),
        contents(reference.path()),
        "a resumed set writes what an uninterrupted one does"
    );
}

#[test]
fn plot_draws_a_run_and_a_sweep_and_rejects_other_directories() {
    let dir = tempfile::tempdir().unwrap();
    let case = case_path("fig2_phi0_0.562.toml");
    let (code, _, stderr) = dilatant(
        &sweep_args(&[&case, "--vary", "physics.slope_deg=25,28", "--out", "s"]),
        dir.path(),
    );
    assert_eq!(code, 0, "{stderr}");
    let (code, stdout, stderr) = dilatant(&["plot", "s/slope_deg=25"], dir.path());
    assert_eq!(code, 0, "{stderr}");
    for name in ["timeseries", "profiles"] {
        for ext in ["png", "svg"] {
            let f = dir
                .path()
                .join(format!("s/slope_deg=25/plots/{name}.{ext}"));
            assert!(stdout.contains(&format!("{name}.{ext}")), "{stdout}");
            common::assert_figure_file(&f);
        }
    }
    let (code, _, stderr) = dilatant(&["plot", "s", "--out", "p"], dir.path());
    assert_eq!(code, 0, "{stderr}");
    for name in ["sweep_scalars", "sweep_timeseries"] {
        common::assert_figure_file(&dir.path().join(format!("p/{name}.png")));
        common::assert_figure_file(&dir.path().join(format!("p/{name}.svg")));
    }
    let (code, _, stderr) = dilatant(&["plot", "."], dir.path());
    assert_eq!(code, 2);
    assert!(stderr.contains("summary.json"), "{stderr}");
}
