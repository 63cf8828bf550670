//! `dilatant reproduce montella2021`: every 1-D run of the paper, its
//! figures 2–12 with the experiments of Pailha et al. (2008) and SedFoam's
//! own runs overlaid, and a report of our numbers beside the paper's.
//!
//! The runs are data: the case files of `cases/montella2021/` (a base case
//! and a `[sweep]` each), embedded in the binary so the command works from
//! any directory. They run through [`crate::runner`] (parallel, unchanged
//! runs skipped, interrupted ones resumed) into `OUT/runs/`, then the
//! figures (PNG and SVG) and `REPORT.md` are written to `OUT/`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use crate::case::Case;
use crate::plot::{Figure, INK, Legend, Mark, PALETTE, Panel, RGBColor, Series};
use crate::results::{Run, Table, experiment};
use crate::runner::{Job, JobResult, Status, run_all};
use crate::sweep::{Point, Sweep, split_case};

/// The suite's case files (name, text).
pub const SUITE: [(&str, &str); 10] = [
    ("fig2", include_str!("../cases/montella2021/fig2.toml")),
    ("fig6", include_str!("../cases/montella2021/fig6.toml")),
    ("fig7", include_str!("../cases/montella2021/fig7.toml")),
    ("fig8", include_str!("../cases/montella2021/fig8.toml")),
    ("fig9", include_str!("../cases/montella2021/fig9.toml")),
    ("fig10", include_str!("../cases/montella2021/fig10.toml")),
    ("fig12", include_str!("../cases/montella2021/fig12.toml")),
    ("table4", include_str!("../cases/montella2021/table4.toml")),
    ("fine", include_str!("../cases/montella2021/fine.toml")),
    ("tight", include_str!("../cases/montella2021/tight.toml")),
];

/// The 2-D box of §3.5 (φ0, case file) and its coarse, short variant.
pub const BOXES: [(&str, &str); 3] = [
    (
        "0.566",
        include_str!("../cases/hele-shaw/hele-shaw_0.566.toml"),
    ),
    (
        "0.580",
        include_str!("../cases/hele-shaw/hele-shaw_0.580.toml"),
    ),
    (
        "0.592",
        include_str!("../cases/hele-shaw/hele-shaw_0.592.toml"),
    ),
];
const QUICK_BOX: &str = include_str!("../cases/hele-shaw/hele-shaw_quick.toml");

/// The K2 of figure 15's columns beside the box's own.
pub const COLUMN_K2: f64 = 1.0;

/// One box of figure 15 and its columns: the same case as a single
/// periodic column (same bed, y mesh, closures and settings) at the box's
/// K2 and at [`COLUMN_K2`].
pub struct BoxJobs {
    pub phi0: &'static str,
    pub boxed: Job,
    pub columns: Vec<Job>,
}

/// The jobs of `reproduce --box` (named `box/<run>`, in `runs_dir/box/`).
pub fn box_jobs(quick: bool, runs_dir: &Path) -> Result<Vec<BoxJobs>, String> {
    let mut out = Vec::new();
    for (phi0, text) in BOXES {
        let (text, origin) = if quick {
            (
                QUICK_BOX,
                "cases/hele-shaw/hele-shaw_quick.toml".to_string(),
            )
        } else {
            (text, format!("cases/hele-shaw/hele-shaw_{phi0}.toml"))
        };
        let job = |name: String, sets: Vec<String>| -> Result<Job, String> {
            let case = Case::parse(text, &origin, &name, &sets).map_err(|e| e.to_string())?;
            Ok(Job {
                dir: runs_dir.join("box").join(&name),
                name: format!("box/{name}"),
                case,
            })
        };
        let bed = vec![format!("bed.phi0={phi0}")];
        let boxed = job(format!("box@phi0={phi0}"), bed.clone())?;
        let mut columns = Vec::new();
        for k2 in [boxed.case.dilatancy.k2, COLUMN_K2] {
            let mut sets = bed.clone();
            sets.extend([
                "mesh.cells_x=1".to_string(),
                "mesh.x_boundary=periodic".to_string(),
                "mesh.length=3e-4".to_string(),
                "mesh.grading_x=1".to_string(),
                format!("dilatancy.k2={k2}"),
            ]);
            columns.push(job(format!("column@phi0={phi0}@k2={k2}"), sets)?);
        }
        out.push(BoxJobs {
            phi0,
            boxed,
            columns,
        });
    }
    Ok(out)
}

/// Draws each finished box with its finished columns into `out/box_phi0=<φ0>/`
/// (`dilatant plot` with `--with` the columns: `box_slope` is figure 15's
/// panel for that φ0) and returns the files and the report's section.
fn box_figures_and_report(boxes: &[BoxJobs], out: &Path) -> Result<(Vec<PathBuf>, String), String> {
    let finished = |job: &Job| crate::runner::summary_of(job).filter(|s| s["status"] == "finished");
    let mut files = Vec::new();
    let mut r = String::new();
    let _ = writeln!(
        r,
        "## The 2-D box (§3.5, figure 15)\n\nEach box beside its column at the box's K2 and at \
         K2 = {COLUMN_K2} (the same case as one periodic column). Probes as SedFoam reads them \
         (docs/OUTPUTS.md): v*_probe is u_probe / √(g d), p*_probe is p_probe over the pressure \
         scale. Figures in `box_phi0=<φ0>/` (`box_slope` is figure 15's panel, `box_fields` the \
         fields of figures 13, 14, 16 and 17).\n\n| φ0 | run | largest v*_probe | at t* | \
         smallest p*_probe | at t* | largest p*_probe | at t* |\n|---|---|---|---|---|---|---|---|"
    );
    for b in boxes {
        let jobs: Vec<&Job> = std::iter::once(&b.boxed).chain(&b.columns).collect();
        let summaries: Vec<_> = jobs.iter().map(|j| finished(j)).collect();
        let with: Vec<PathBuf> = jobs[1..]
            .iter()
            .zip(&summaries[1..])
            .filter(|(_, s)| s.is_some())
            .map(|(c, _)| c.dir.clone())
            .collect();
        if summaries[0].is_some() {
            let dir = out.join(format!("box_phi0={}", b.phi0));
            files.extend(
                crate::plot_run::plot_dir(&b.boxed.dir, &dir, &with).map_err(|e| match e {
                    crate::plot_run::PlotError::Input(m) | crate::plot_run::PlotError::Io(m) => m,
                })?,
            );
        }
        for (job, summary) in jobs.iter().zip(summaries) {
            let cells = match (summary, Run::load(&job.dir)) {
                (Some(s), Ok(run)) => {
                    let (tv, vs, ps) = (
                        s["time_scale"].as_f64().unwrap_or(f64::NAN),
                        s["velocity_scale"].as_f64().unwrap_or(f64::NAN),
                        s["pressure_scale"].as_f64().unwrap_or(f64::NAN),
                    );
                    let cell = |column: &str, smallest: bool, scale: f64| {
                        let (v, t) = extreme(&run, column, f64::NEG_INFINITY, smallest);
                        if v.is_nan() {
                            "– | –".to_string()
                        } else {
                            format!("{:.4} | {:.3e}", v / scale, t / tv)
                        }
                    };
                    format!(
                        "{} | {} | {}",
                        cell("u_probe", false, vs),
                        cell("p_probe", true, ps),
                        cell("p_probe", false, ps)
                    )
                }
                _ => "not finished | | | | |".into(),
            };
            let _ = writeln!(r, "| {} | `{}` | {cells} |", b.phi0, job.name);
        }
    }
    Ok((files, r))
}

/// SedFoam's runs: (label, time series).
const SEDFOAM: [(&str, &str); 2] = [
    (
        "SedFoam, φ0 = 0.562",
        include_str!("../data/sedfoam_runs/timeseries_loose_phi0562.csv"),
    ),
    (
        "SedFoam, φ0 = 0.591",
        include_str!("../data/sedfoam_runs/timeseries_dense_phi0591.csv"),
    ),
];

/// SedFoam's runs: extremes and end values (data/sedfoam_runs/).
const SEDFOAM_SUMMARY: &str = include_str!("../data/sedfoam_runs/summary.csv");

/// Options of a reproduction.
#[derive(Clone, Debug)]
pub struct Options {
    pub out: PathBuf,
    pub threads: usize,
    /// Coarser mesh and shorter runs, the same figures and report.
    pub quick: bool,
    pub progress: bool,
    pub interrupt: Arc<AtomicBool>,
    /// Also the 2-D box of §3.5 and its columns (figure 15).
    pub boxes: bool,
}

/// What a reproduction produced.
#[derive(Debug)]
pub struct Reproduction {
    pub results: Vec<JobResult>,
    /// The figures drawn (name, figure), and their files.
    pub drawn: Vec<(String, Figure)>,
    pub figures: Vec<PathBuf>,
    pub report: PathBuf,
}

/// One case file of the suite, expanded.
pub struct SuiteSweep {
    pub file: &'static str,
    pub sweep: Sweep,
    pub jobs: Vec<(Point, Job)>,
}

/// The sweeps of the suite, with their jobs (named `suite/point`, in
/// `runs_dir/suite/point`).
pub fn jobs(quick: bool, runs_dir: &Path) -> Result<Vec<SuiteSweep>, String> {
    let mut out = Vec::new();
    for (file, text) in SUITE {
        let (base, sweep) = split_case(text).map_err(|e| format!("{file}: {e}"))?;
        let sweep = sweep.ok_or_else(|| format!("{file}: no [sweep]"))?;
        let mut extra: Vec<String> = Vec::new();
        if quick {
            // The steady state keeps the default mesh: 125 cells put it
            // 2 % above its closed form.
            let cells = if file == "fine" || file == "table4" {
                250
            } else {
                125
            };
            extra.push(format!("mesh.cells_y={cells}"));
            if file != "table4" {
                extra.push("time.end=200".into());
            }
            if file == "tight" {
                extra.push("solver.tolerance=3e-5".into());
            }
        }
        let origin = format!("cases/montella2021/{file}.toml");
        let mut jobs =
            crate::sweep::jobs(&base, &origin, file, &sweep, &extra, &runs_dir.join(file))?;
        for (_, job) in &mut jobs {
            job.name = format!("{file}/{}", job.name);
        }
        out.push(SuiteSweep { file, sweep, jobs });
    }
    Ok(out)
}

/// Runs the suite, draws the figures, writes the report.
pub fn reproduce(opts: &Options) -> Result<Reproduction, String> {
    let runs_dir = opts.out.join("runs");
    let sweeps = jobs(opts.quick, &runs_dir)?;
    let boxes = if opts.boxes {
        box_jobs(opts.quick, &runs_dir)?
    } else {
        Vec::new()
    };
    let mut plain: Vec<Job> = sweeps
        .iter()
        .flat_map(|s| s.jobs.iter().map(|(_, j)| j.clone()))
        .collect();
    let suite_jobs = plain.len();
    // The boxes first: they take the longest.
    let box_list: Vec<Job> = boxes
        .iter()
        .flat_map(|b| std::iter::once(b.boxed.clone()).chain(b.columns.iter().cloned()))
        .collect();
    plain.splice(0..0, box_list);
    let results = run_all(&plain, opts.threads, &opts.interrupt, opts.progress);
    let box_count = plain.len() - suite_jobs;
    let (plain, suite_results) = (&plain[box_count..], &results[box_count..]);
    let mut done = 0;
    for s in &sweeps {
        let mine = &suite_results[done..done + s.jobs.len()];
        done += s.jobs.len();
        let path = runs_dir.join(s.file).join("sweep.csv");
        crate::output::write_atomic(&path, &crate::sweep::table_csv(&s.sweep, &s.jobs, mine))
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if results.iter().any(|r| r.status == Status::Interrupted) {
        return Ok(Reproduction {
            results,
            drawn: Vec::new(),
            figures: Vec::new(),
            report: PathBuf::new(),
        });
    }
    // The finished runs of this build and case (a failed run's partial
    // outputs are not drawn or tabulated: the report lists it instead).
    let mut runs: BTreeMap<String, Run> = BTreeMap::new();
    for (job, r) in plain.iter().zip(suite_results) {
        let finished = crate::runner::summary_of(job).is_some_and(|s| s["status"] == "finished");
        if let (true, Ok(run)) = (finished, Run::load(&r.dir)) {
            runs.insert(r.name.clone(), run);
        }
    }
    let drawn = figures(&runs)?;
    let mut files = Vec::new();
    for (name, f) in &drawn {
        files.extend(crate::plot::save(f, &opts.out.join(name))?);
    }
    let report = opts.out.join("REPORT.md");
    let mut text = report_text(&runs, suite_results, opts.quick);
    if !boxes.is_empty() {
        let (box_files, section) = box_figures_and_report(&boxes, &opts.out)?;
        files.extend(box_files);
        text.push('\n');
        text.push_str(&section);
    }
    crate::output::write_atomic(&report, text.as_bytes())
        .map_err(|e| format!("{}: {e}", report.display()))?;
    Ok(Reproduction {
        results,
        drawn,
        figures: files,
        report,
    })
}

/// The run of `suite` whose varied keys have these values (by leaf name;
/// numbers compared as numbers, so `25` finds `slope_deg=25.0`).
fn find<'a>(
    runs: &'a BTreeMap<String, Run>,
    suite: &str,
    want: &[(&str, Value)],
) -> Option<&'a Run> {
    runs.iter()
        .filter_map(|(name, run)| Some((name.strip_prefix(suite)?.strip_prefix('/')?, run)))
        .find(|(point, _)| {
            let have: Vec<(&str, &str)> = point
                .split('@')
                .filter_map(|kv| kv.split_once('='))
                .collect();
            have.len() == want.len()
                && want
                    .iter()
                    .all(|(leaf, value)| have.iter().any(|(k, v)| k == leaf && value.matches(v)))
        })
        .map(|(_, run)| run)
}

/// A varied key's value, for [`find`].
#[derive(Clone, Copy, Debug)]
enum Value {
    Num(f64),
    Text(&'static str),
}

impl Value {
    fn matches(&self, text: &str) -> bool {
        match self {
            Value::Num(x) => text
                .parse::<f64>()
                .is_ok_and(|y| (x - y).abs() <= 1e-12 * x.abs().max(1.0)),
            Value::Text(t) => *t == text,
        }
    }
}

use Value::{Num, Text};

/// A run to draw: (suite, its point, label, φ0, mark, colour index).
type Member = (
    &'static str,
    Vec<(&'static str, Value)>,
    String,
    f64,
    Mark,
    usize,
);

fn line(label: String, points: Vec<(f64, f64)>, k: usize, mark: Mark) -> Series {
    Series {
        label: Some(label),
        points,
        color: PALETTE[k % PALETTE.len()],
        mark,
    }
}

fn exp_series(label: String, points: Vec<(f64, f64)>, color: RGBColor) -> Series {
    Series {
        label: Some(label),
        points,
        color,
        mark: Mark::Points,
    }
}

/// Panels (a) v* and (b) p* against t* for runs (name, label, φ0, mark),
/// with the experiments of their φ0.
fn velocity_pressure(runs: &BTreeMap<String, Run>, members: &[Member], title: &str) -> Vec<Panel> {
    let mut v = Panel {
        title: format!("(a) {title}: surface velocity"),
        x_label: "t* = t / √(d/g)".into(),
        y_label: "v* = u_surf / √(g d)".into(),
        legend: Legend::UpperRight,
        ..Panel::default()
    };
    let mut p = Panel {
        title: format!("(b) {title}: basal excess pore pressure"),
        x_label: "t*".into(),
        y_label: "p* = p / (ρf g h0)".into(),
        legend: Legend::Hidden,
        ..Panel::default()
    };
    let mut shown = Vec::new();
    // Experiments in their run's colour when every run has its own φ0,
    // else in black.
    let distinct = members
        .iter()
        .all(|m| members.iter().filter(|o| o.3 == m.3).count() == 1);
    for (suite, point, label, phi0, mark, k) in members {
        let Some(run) = find(runs, suite, point) else {
            continue;
        };
        v.series.push(line(
            label.clone(),
            run.against_t_star("u_surf_star"),
            *k,
            *mark,
        ));
        p.series.push(line(
            label.clone(),
            run.against_t_star("p_bottom_star"),
            *k,
            *mark,
        ));
        if let Some(e) = experiment(*phi0)
            && !shown.contains(&e.phi0.to_bits())
        {
            shown.push(e.phi0.to_bits());
            let label = format!("exp. φ0 = {}", e.phi0);
            let color = if distinct {
                PALETTE[*k % PALETTE.len()]
            } else {
                INK
            };
            v.series.push(exp_series(label.clone(), e.velocity, color));
            p.series.push(exp_series(label, e.pressure, color));
        }
    }
    vec![v, p]
}

/// The last component of a dotted key.
fn leaf(key: &'static str) -> &'static str {
    key.rsplit('.').next().unwrap_or(key)
}

fn fig(panels: Vec<Panel>, columns: usize) -> Figure {
    Figure {
        panels,
        columns,
        panel_size: (560, 400),
    }
}

/// φ_∞(I_v) of (2.14) for the present rheology, on a log range of I_v.
fn phi_inf_curve(phi_c: f64, lo: f64, hi: f64) -> Vec<(f64, f64)> {
    (0..=60)
        .map(|k| {
            let iv = lo * (hi / lo).powf(k as f64 / 60.0);
            (iv, phi_c / (1.0 + iv.sqrt()))
        })
        .collect()
}

/// The figures, by file name (without extension).
fn figures(runs: &BTreeMap<String, Run>) -> Result<Vec<(String, Figure)>, String> {
    let mut figures = Vec::new();
    let mut save = |name: &str, f: Figure| -> Result<(), String> {
        figures.push((name.to_string(), f));
        Ok(())
    };
    let phis2 = [0.562, 0.578, 0.583, 0.592];
    let members = |suite: &'static str, values: &[f64]| -> Vec<Member> {
        values
            .iter()
            .enumerate()
            .map(|(k, v)| {
                (
                    suite,
                    vec![("phi0", Num(*v))],
                    format!("φ0 = {v}"),
                    *v,
                    Mark::Line,
                    k,
                )
            })
            .collect()
    };
    // Figure 2 and 6.
    for (suite, title) in [
        ("fig2", "present rheology"),
        ("fig6", "Chèvremont rheology"),
    ] {
        let m = members(suite, &phis2);
        save(
            &format!("figure{}", &suite[3..]),
            fig(velocity_pressure(runs, &m, title), 2),
        )?;
    }
    // Figures 3 and 4: profiles of the densest and loosest beds.
    for (number, phi0, times) in [
        ("3", 0.592, [0.0, 50.0, 100.0, 200.0, 400.0]),
        ("4", 0.562, [0.0, 1.0, 5.0, 20.0, 100.0]),
    ] {
        let Some(run) = find(runs, "fig2", &[("phi0", Num(phi0))]) else {
            continue;
        };
        let mut panels = crate::plot_run::profile_panels(
            run,
            &times,
            &crate::plot_run::PROFILE_FIELDS[..4],
            &format!(", φ0 = {phi0}"),
        );
        for p in &mut panels {
            p.y_range = Some((0.0, 6.0));
        }
        save(&format!("figure{number}"), fig(panels, 2))?;
    }
    // Figure 5: depth averages.
    let beds: Vec<(String, &Run)> = [0.562, 0.583, 0.592]
        .into_iter()
        .filter_map(|phi0| {
            Some((
                format!("φ0 = {phi0}"),
                find(runs, "fig2", &[("phi0", Num(phi0))])?,
            ))
        })
        .collect();
    save("figure5", fig(packing_panels("", &beds), 2))?;
    // Figures 7–9: sensitivity, loosest dashed, densest solid.
    for (number, suite, key, values, what) in [
        ("7", "fig7", "k1", vec![0.04, 0.4, 4.0, 10.0], "K1"),
        ("8", "fig8", "k2", vec![0.1, 1.0, 10.0], "K2"),
        (
            "9",
            "fig9",
            "permeability_factor",
            vec![1.0, 0.6666666666666666, 0.2],
            "permeability ×",
        ),
    ] {
        let mut m = Vec::new();
        for (phi0, mark) in [(0.562, Mark::Dashed), (0.592, Mark::Line)] {
            for (k, v) in values.iter().enumerate() {
                let shown = if key == "permeability_factor" {
                    format!("{:.3}", v)
                } else {
                    format!("{v}")
                };
                m.push((
                    suite,
                    vec![("phi0", Num(phi0)), (leaf(key), Num(*v))],
                    format!("φ0 = {phi0}, {what} {shown}"),
                    phi0,
                    mark,
                    k,
                ));
            }
        }
        let mut panels = velocity_pressure(runs, &m, &format!("{what} sensitivity"));
        if number == "8" {
            for (title, column) in [
                ("(c) contact pressure, φ0 = 0.592, t = 100 s", "p_contact"),
                (
                    "(d) shear-induced pressure, φ0 = 0.592, t = 100 s",
                    "p_shear",
                ),
            ] {
                let mut panel = Panel {
                    title: title.into(),
                    x_label: format!("{column} [Pa]"),
                    y_label: "y [mm]".into(),
                    y_range: Some((0.0, 6.0)),
                    ..Panel::default()
                };
                for (k, v) in values.iter().enumerate() {
                    if let Some(run) = find(runs, "fig8", &[("phi0", Num(0.592)), ("k2", Num(*v))])
                    {
                        panel.series.push(line(
                            format!("K2 = {v}"),
                            run.bed_profile(100.0, column, 1.0),
                            k,
                            Mark::Line,
                        ));
                    }
                }
                panels.push(panel);
            }
        }
        save(&format!("figure{number}"), fig(panels, 2))?;
    }
    // Figure 10: slopes.
    {
        let mut panels = Vec::new();
        for (column, what, letter) in [
            ("u_surf_star", "v*", ["a", "b", "c"]),
            ("p_bottom_star", "p*", ["d", "e", "f"]),
        ] {
            for (slope, l) in [25.0, 28.0, 30.0].iter().zip(letter) {
                let mut panel = Panel {
                    title: format!("({l}) θ = {slope}°"),
                    x_label: "t*".into(),
                    y_label: what.into(),
                    ..Panel::default()
                };
                for (k, phi0) in [0.562, 0.580, 0.590].iter().enumerate() {
                    if let Some(run) = find(
                        runs,
                        "fig10",
                        &[("slope_deg", Num(*slope)), ("phi0", Num(*phi0))],
                    ) {
                        panel.series.push(line(
                            format!("φ0 = {phi0}"),
                            run.against_t_star(column),
                            k,
                            Mark::Line,
                        ));
                    }
                }
                panels.push(panel);
            }
        }
        save("figure10", fig(panels, 3))?;
    }
    // Figure 11: φ0 = 0.580 at three slopes.
    let slopes: Vec<(String, &Run)> = [25.0, 28.0, 30.0]
        .into_iter()
        .filter_map(|slope| {
            let run = find(
                runs,
                "fig10",
                &[("slope_deg", Num(slope)), ("phi0", Num(0.58))],
            )?;
            Some((format!("θ = {slope}°"), run))
        })
        .collect();
    save("figure11", fig(packing_panels(", φ0 = 0.580", &slopes), 2))?;
    // Figure 12: pressure minimum and I_b against the slope.
    {
        let slopes = [24.0, 26.0, 28.0, 30.0, 32.0];
        let mut a = Panel {
            title: "(a) basal pore-pressure minimum after 1 s, with (3.5)".into(),
            x_label: "θ [°]".into(),
            y_label: "min p [Pa]".into(),
            legend: Legend::LowerLeft,
            ..Panel::default()
        };
        let mut b = Panel {
            title: "(b) I_b (3.6) at the end of the run".into(),
            x_label: "θ [°]".into(),
            y_label: "I_b".into(),
            log_y: true,
            legend: Legend::LowerRight,
            ..Panel::default()
        };
        for (k, phi0) in [0.555, 0.580, 0.590].iter().enumerate() {
            let mut pa = Vec::new();
            let mut pb = Vec::new();
            for slope in slopes {
                if let Some(run) = find(
                    runs,
                    "fig12",
                    &[("slope_deg", Num(slope)), ("phi0", Num(*phi0))],
                ) {
                    pa.push((slope, min_after_tilt(run).0));
                    pb.push((slope, bulk_viscous_number(run)));
                }
            }
            a.series.push(Series {
                label: Some(format!("φ0 = {phi0}")),
                points: pa,
                color: PALETTE[k],
                mark: Mark::Points,
            });
            b.series.push(Series {
                label: Some(format!("φ0 = {phi0}")),
                points: pb,
                color: PALETTE[k],
                mark: Mark::Points,
            });
        }
        let material = runs
            .iter()
            .find(|(n, _)| n.starts_with("fig12/"))
            .map(|(_, r)| r.case.clone());
        for (phi0, delta, k) in [(0.585, 0.0, 3), (0.592, 0.028, 4)] {
            let Some(case) = &material else { break };
            a.series.push(Series {
                label: Some(format!("(3.5), φ0 = {phi0}, δ = {delta}")),
                points: (0..=40)
                    .map(|i| 23.0 + 0.25 * i as f64)
                    .map(|t| (t, analytic_drop(case, t, phi0, delta)))
                    .filter(|p| p.1 <= 0.0)
                    .collect(),
                color: PALETTE[k],
                mark: Mark::Dashed,
            });
        }
        save("figure12a", fig(vec![a], 1))?;
        save("figure12b", fig(vec![b], 1))?;
    }
    // Ours against SedFoam's runs at its tutorial time step.
    {
        let mut v = Panel {
            title: "(a) surface velocity: dilatant against SedFoam (tutorial Δt)".into(),
            x_label: "t*".into(),
            y_label: "v*".into(),
            ..Panel::default()
        };
        let mut p = Panel {
            title: "(b) basal excess pore pressure".into(),
            x_label: "t*".into(),
            y_label: "p*".into(),
            legend: Legend::Hidden,
            ..Panel::default()
        };
        for (k, (suite, phi0, label)) in [
            ("fig2", 0.562, "dilatant, φ0 = 0.562, 250 cells"),
            ("fine", 0.562, "dilatant, φ0 = 0.562, 1000 cells"),
            ("fig2", 0.592, "dilatant, φ0 = 0.592, 250 cells"),
            ("fine", 0.592, "dilatant, φ0 = 0.592, 1000 cells"),
        ]
        .into_iter()
        .enumerate()
        {
            let key = [("preset", Text("montella2021")), ("phi0", Num(phi0))];
            let run = if suite == "fine" {
                find(runs, suite, &key)
            } else {
                find(runs, suite, &key[1..])
            };
            if let Some(run) = run {
                v.series.push(line(
                    label.into(),
                    run.against_t_star("u_surf_star"),
                    k,
                    Mark::Line,
                ));
                p.series.push(line(
                    label.into(),
                    run.against_t_star("p_bottom_star"),
                    k,
                    Mark::Line,
                ));
            }
        }
        for (j, (label, text)) in SEDFOAM.iter().enumerate() {
            let t = Table::parse(text);
            let cut =
                |pts: Vec<(f64, f64)>| pts.into_iter().filter(|p| p.0 <= 1.5e5).collect::<Vec<_>>();
            v.series.push(line(
                label.to_string(),
                cut(t.xy("t_star", 1.0, "us_surf_over_sqrtgd", 1.0)),
                4 + j,
                Mark::Dashed,
            ));
            p.series.push(line(
                label.to_string(),
                cut(t.xy("t_star", 1.0, "pf_bottom_star", 1.0)),
                4 + j,
                Mark::Dashed,
            ));
        }
        save("sedfoam_comparison", fig(vec![v, p], 2))?;
    }
    Ok(figures)
}

/// (a) φ̄ against t* and (b) φ̄ against Ī_v with (2.14), for labelled runs.
fn packing_panels(suffix: &str, members: &[(String, &Run)]) -> Vec<Panel> {
    let mut a = Panel {
        title: format!("(a) mean packing{suffix}"),
        x_label: "t*".into(),
        y_label: "φ̄".into(),
        ..Panel::default()
    };
    let mut b = Panel {
        title: "(b) φ̄ against Ī_v, with (2.14)".into(),
        x_label: "Ī_v".into(),
        y_label: "φ̄".into(),
        log_x: true,
        legend: Legend::LowerLeft,
        ..Panel::default()
    };
    for (k, (label, run)) in members.iter().enumerate() {
        let mean = run.against_t_star("phi_mean");
        a.series.push(line(label.clone(), mean, k, Mark::Line));
        let path = run.series.xy("iv_mean", 1.0, "phi_mean", 1.0);
        b.series.push(line(label.clone(), path, k, Mark::Line));
    }
    if let Some((_, run)) = members.first() {
        b.series.push(Series {
            label: Some("(2.14) φc/(1 + √I_v)".into()),
            points: phi_inf_curve(run.case.rheology.resolve().phi_c, 1e-6, 1e-1),
            color: INK,
            mark: Mark::Dashed,
        });
    }
    vec![a, b]
}

/// I_b of (3.6) at the end of a run, with the bed height at the tilt by
/// the half-maximum surface (`h_bed_initial`): the paper's h0 (the highest
/// cell with φ > 0.55) leaves out the top third of a φ0 = 0.555 bed.
fn bulk_viscous_number(run: &Run) -> f64 {
    let c = &run.case;
    let p = &c.physics;
    let u = run.num("u_surf_final").abs();
    let h0 = run.num("h_bed_initial");
    2.0 * p.nu_f * p.rho_f * u
        / ((p.rho_s - p.rho_f)
            * p.gravity
            * h0
            * h0
            * c.rheology.resolve().phi_c
            * p.slope_deg.to_radians().cos())
}

/// The pore-pressure drop of a dense bed at equality in (3.4), as the
/// paper's figure 12 draws it: p = p̃ cos θ (1 - tan θ/(μs + δ)) with
/// p̃ = cos θ φ0 Δρ g h0 and h0 = M/φ0 (a drop where tan θ > μs + δ),
/// for the material of `case` at slope θ.
pub fn analytic_drop(case: &Case, slope_deg: f64, phi0: f64, delta: f64) -> f64 {
    let p = &case.physics;
    let th = slope_deg.to_radians();
    let h0 = case.bed.grain_volume / phi0;
    let p_tilde = th.cos() * phi0 * (p.rho_s - p.rho_f) * p.gravity * h0;
    p_tilde * th.cos() * (1.0 - th.tan() / (case.rheology.resolve().mu_s + delta))
}

/// RMSE of the run's surface velocity against the experiment's: over the
/// experiment's points at 0 ≤ t ≤ the run's end, ours linearly
/// interpolated to their times. (mm/s, and relative to the mean of the
/// experiment's velocity over the same points.)
fn rmse(run: &Run, phi0: f64) -> Option<(f64, f64)> {
    let v = experiment(phi0)?.velocity;
    let (scale_t, scale_v) = (run.num("time_scale"), run.num("velocity_scale"));
    let (mut sum, mut mean, mut n) = (0.0, 0.0, 0.0);
    for (t_star, v_star) in v {
        let ours = run.interp(t_star * scale_t, "u_surf") * 1e3;
        let exp = v_star * scale_v * 1e3;
        if ours.is_finite() {
            sum += (ours - exp).powi(2);
            mean += exp;
            n += 1.0;
        }
    }
    (n > 0.0).then(|| ((sum / n).sqrt(), (sum / n).sqrt() / (mean / n)))
}

/// Time after the tilt from which the pore-pressure minimum is that of
/// dilatancy: the bed's elastic swelling at the tilt (docs/MODEL.md §6)
/// gives a suction of its own within the first tenths of a second.
const AFTER_TILT: f64 = 1.0;

/// The lowest basal pore pressure after [`AFTER_TILT`], and when.
fn min_after_tilt(run: &Run) -> (f64, f64) {
    extreme(run, "p_bottom", AFTER_TILT, true)
}

/// The smallest (or largest) finite value of series `column` at t > `after`,
/// and its time; NaNs if there is none.
fn extreme(run: &Run, column: &str, after: f64, smallest: bool) -> (f64, f64) {
    let (t, v) = (run.series.col("t"), run.series.col(column));
    t.iter()
        .zip(v)
        .filter(|(t, v)| **t > after && v.is_finite())
        .fold((f64::NAN, f64::NAN), |(vm, tm), (t, v)| {
            if vm.is_nan() || (smallest && *v < vm) || (!smallest && *v > vm) {
                (*v, *t)
            } else {
                (vm, tm)
            }
        })
}

/// The beds with their own mesh and time-step study (fine.toml,
/// tight.toml): (rheology preset, φ0).
const STUDIED: [(&str, f64); 4] = [
    ("montella2021", 0.562),
    ("montella2021", 0.592),
    ("chevremont2019", 0.562),
    ("chevremont2019", 0.592),
];

/// The suite file of the 25° runs of a rheology.
fn suite_of(preset: &str) -> &'static str {
    if preset == "chevremont2019" {
        "fig6"
    } else {
        "fig2"
    }
}

/// The numerical error of a quantity `f` of the default 25° run of a
/// rheology at φ0: the larger of its differences to the same case on 1000
/// cells and at tolerance 1e-5. A bed without its own study gets the
/// relative error of the studied bed of its rheology nearest in φ0, which
/// is returned beside the error.
fn numerical_error(
    runs: &BTreeMap<String, Run>,
    preset: &'static str,
    phi0: f64,
    f: &dyn Fn(&Run) -> f64,
) -> (f64, Option<f64>) {
    let study = |phi0: f64| -> f64 {
        let Some(d) = find(runs, suite_of(preset), &[("phi0", Num(phi0))]) else {
            return f64::NAN;
        };
        ["fine", "tight"]
            .into_iter()
            .filter_map(|s| find(runs, s, &[("preset", Text(preset)), ("phi0", Num(phi0))]))
            .map(|o| (f(d) - f(o)).abs())
            .fold(f64::NAN, f64::max)
    };
    if STUDIED.contains(&(preset, phi0)) {
        return (study(phi0), None);
    }
    let nearest = STUDIED
        .iter()
        .filter(|(p, _)| *p == preset)
        .map(|(_, x)| *x)
        .min_by(|a, b| (a - phi0).abs().total_cmp(&(b - phi0).abs()));
    let Some(near) = nearest else {
        return (f64::NAN, None);
    };
    let value = |x: f64| find(runs, suite_of(preset), &[("phi0", Num(x))]).map_or(f64::NAN, f);
    let relative = study(near) / value(near).abs();
    (relative * value(phi0).abs(), Some(near))
}

/// The first time at which a curve (t, v) reaches `level`, linearly
/// interpolated between its points.
pub fn first_crossing(curve: &[(f64, f64)], level: f64) -> Option<f64> {
    let k = curve.iter().position(|p| p.1 >= level)?;
    if k == 0 {
        return Some(curve[0].0);
    }
    let (a, b) = (curve[k - 1], curve[k]);
    Some(a.0 + (level - a.1) / (b.1 - a.1) * (b.0 - a.0))
}

/// Trigger time [s] of a run: the first time its surface velocity reaches
/// half of the closed-form steady velocity of its case.
fn trigger_time(run: &Run) -> f64 {
    let level = 0.5 * run.num("steady_u_surf_star");
    first_crossing(&run.series.xy("t", 1.0, "u_surf_star", 1.0), level).unwrap_or(f64::NAN)
}

/// The experiments' steady surface velocity v*∞ (the paper's table 4).
const EXPERIMENT_V_INF: f64 = 0.0120;

/// Trigger time [s] of the experiment of φ0, by the same definition with
/// the experiments' v*∞; NaN without experiment, +∞ if not reached within
/// its record.
fn experiment_trigger(phi0: f64, time_scale: f64) -> f64 {
    match experiment(phi0) {
        None => f64::NAN,
        Some(e) => first_crossing(&e.velocity, 0.5 * EXPERIMENT_V_INF)
            .map_or(f64::INFINITY, |t| t * time_scale),
    }
}

/// A number with its uncertainty: the error to two significant digits
/// and the number to the same decimal place (`0.03198 ± 0.00022`,
/// `403 ± 15`); `digits` decimals where the error is zero or unknown.
fn with_error(v: f64, e: f64, digits: usize) -> String {
    if !v.is_finite() {
        return "–".into();
    }
    if !e.is_finite() {
        return format!("{v:.digits$}");
    }
    if e <= 1e-12 * v.abs().max(1e-300) {
        return format!("{v:.digits$} ± 0");
    }
    let decimals = (1 - e.log10().floor() as i32).clamp(0, 12) as usize;
    format!("{v:.decimals$} ± {e:.decimals$}")
}

/// Values of the suite the paper does not give, chosen here.
const CHOICES: &str = "K1 = 0.4 and 10 beside the paper's 0.04 and 4 (figure 7); \
K2 = 0.1, 1 and 10 (figure 8: the paper names no value; 10 is the largest the printed \
closures accept, and the same bound is kept here); θ = 24°–32° in steps of 2° for \
figure 12 (the present rheology yields at 23.0°); 600 s after the tilt for every \
transient (the experiments last about 150 s loose and 514 s dense); the steady state of \
table 4 as the loosest bed (φ0 = 0.562, which reaches it first) after 3000 s; the \
numerical study of fine.toml and tight.toml.";

fn report_text(runs: &BTreeMap<String, Run>, results: &[JobResult], quick: bool) -> String {
    let mut r = String::new();
    macro_rules! w {
        ($($arg:tt)*) => { let _ = writeln!(r, $($arg)*); };
    }
    w!("# Montellà et al. (2021), 1-D results reproduced by dilatant\n");
    w!(
        "Generated by `dilatant reproduce montella2021{}` ({} runs, build {}). Figures beside \
         this file (PNG and SVG), every run in `runs/<suite>/<point>/` with a `sweep.csv` per \
         suite; the cases are `cases/montella2021/` of the repository.\n",
        if quick { " --quick" } else { "" },
        results.len(),
        crate::simulation::CHECKPOINT_VERSION
    );
    if quick {
        w!(
            "**Quick mode**: 125 cells, 200 s after the tilt (the mesh study on 250 cells; the \
             steady state as in the full suite): a smoke test of the pipeline; the numbers are \
             not for comparison.\n"
        );
    }
    let failed: Vec<&JobResult> = results
        .iter()
        .filter(|x| matches!(x.status, Status::Failed(_)))
        .collect();
    if !failed.is_empty() {
        w!("**Failed runs** (left out of the figures and tables):\n");
        for f in failed {
            if let Status::Failed(m) = &f.status {
                w!("- `{}`: {m}", f.name);
            }
        }
        w!();
    }
    w!("## How to read the numbers\n");
    let study = if quick {
        "250 cells (quick mode's default is 125) and at a local-error tolerance of 3e-5 (the \
         default is 1e-4)"
    } else {
        "1000 cells (the default is 250) and at a local-error tolerance of 1e-5 (the default is \
         1e-4)"
    };
    w!(
        "Each number of ours in the tables of figures 2 and 6 and of table 4 carries ± its \
         numerical error: the larger of its differences to the same case on {study}. The studied \
         beds are φ0 = 0.562 and 0.592 with each rheology; φ0 = 0.578 and 0.583 get the relative \
         error of the studied bed of their rheology nearest in φ0 (marked †), and the figure-12 \
         pressures that of the 25° dense bed: estimates, not measurements. A time read on the \
         output rows (every {} s) is uncertain by at least half a row. φ̄, Ī_v, I_b and the RMSE \
         carry no error bar. Where the paper is silent we chose: {CHOICES}{}\n",
        runs.values()
            .next()
            .map_or(f64::NAN, |x| x.case.time.sample_interval),
        if quick {
            " (Quick mode: the transients run to 200 s.)"
        } else {
            ""
        }
    );
    let time_scale = runs
        .values()
        .next()
        .map_or(f64::NAN, |x| x.num("time_scale"));
    // Table 4.
    w!("## Table 4: steady surface velocity\n");
    w!(
        "| quantity | ours | paper | experiment | closed form (docs/MODEL.md §8) | steady state of this column | ours vs paper | note |"
    );
    w!("|---|---|---|---|---|---|---|---|");
    let v_end = |x: &Run| x.num("u_surf_star_final");
    for (preset, label, paper) in [
        ("montella2021", "v*∞, present rheology", 0.0123),
        ("chevremont2019", "v*∞, Chèvremont rheology", 0.0821),
    ] {
        let Some(run) = find(runs, "table4", &[("preset", Text(preset))]) else {
            continue;
        };
        let ours = v_end(run);
        // The error of the loose bed's v*(600 s), relatively.
        let (e600, _) = numerical_error(runs, preset, 0.562, &v_end);
        let loose = find(runs, suite_of(preset), &[("phi0", Num(0.562))]).map_or(f64::NAN, v_end);
        let e = ours * e600 / loose;
        let diff = ours / paper - 1.0;
        let note = if diff.abs() <= 0.10 {
            "within 10 %".to_string()
        } else if (ours - paper).abs() <= e {
            "differs by more than 10 % but within our numerical error: run finer".to_string()
        } else {
            format!(
                "differs by {:+.0} %, beyond our error: see below",
                100.0 * diff
            )
        };
        w!(
            "| {label} | {} | {paper} | {} | {:.5} | {:.5} | {:+.1} % | {note} |",
            with_error(ours, e, 5),
            if preset == "montella2021" {
                format!("{EXPERIMENT_V_INF}")
            } else {
                "–".into()
            },
            run.num("steady_u_surf_star"),
            run.num("steady_u_surf_star_column"),
            100.0 * diff
        );
    }
    if let Some(run) = find(runs, "table4", &[("preset", Text("montella2021"))]) {
        let ours = v_end(run);
        let (closed, column) = (
            run.num("steady_u_surf_star"),
            run.num("steady_u_surf_star_column"),
        );
        let sedfoam = Table::parse(SEDFOAM_SUMMARY);
        let loose = sedfoam
            .col("phi0")
            .iter()
            .position(|p| (p - 0.562).abs() < 0.001);
        let at = |c: &str| loose.map_or(f64::NAN, |k| sedfoam.col(c)[k]);
        w!(
            "\nOurs: v* of the loosest bed {} s after the tilt, {:+.2} % from the closed form of \
             the uniform layer (docs/MODEL.md §8, this case's closures) and {:+.2} % from the \
             steady state of this column (which adds the top wall's Couette stress and the φ_pl \
             clip); that gap is larger than our error bar and its source is not isolated. The \
             error bar is that of the same bed's v* at the end of its transient run, applied \
             relatively. SedFoam's own run of this bed at its tutorial time step \
             (data/sedfoam_runs/) has v* = {:.5} at {:.0} s after the tilt. The paper's 0.0123 is \
             neither that nor the closed form (0.0118 with SedFoam's closures), and the paper does \
             not say how it was obtained.\n",
            run.num("t_final"),
            100.0 * (ours / closed - 1.0),
            100.0 * (ours / column - 1.0),
            at("us_end"),
            at("aval_sim_s")
        );
    }
    // RMSE.
    w!("## Table 4: RMSE of the surface velocity against the experiments\n");
    w!(
        "Definition (ours; the paper does not state its own): the root mean square of \
         u_surf − u_exp over the experiment's points (every digitised point from the tilt to the \
         end of the record or of our run, whichever comes first), our u_surf interpolated \
         linearly in time to each point; in mm/s, and relative to the mean of u_exp over the \
         same points. The experiment of φ0 = 0.584 stands for φ0 = 0.583.\n"
    );
    w!("| rheology | φ0 = 0.562 | φ0 = 0.583 | φ0 = 0.592 |");
    w!("|---|---|---|---|");
    for (preset, label, paper) in [
        ("montella2021", "present", "0.302, 0.585, 0.332"),
        ("chevremont2019", "Chèvremont", "77.86, 48.42, 30.54"),
    ] {
        let cells: Vec<String> = [0.562, 0.583, 0.592]
            .iter()
            .map(|phi0| {
                find(runs, suite_of(preset), &[("phi0", Num(*phi0))])
                    .and_then(|run| rmse(run, *phi0))
                    .map_or("–".into(), |(a, b)| {
                        format!("{a:.3} mm/s ({:.0} %)", 100.0 * b)
                    })
            })
            .collect();
        w!("| {label}, ours | {} |", cells.join(" | "));
        w!(
            "| {label}, paper (unit not stated) | {} |",
            paper.replace(", ", " | ")
        );
    }
    let ratio: Vec<String> = [0.562, 0.583, 0.592]
        .iter()
        .filter_map(|phi0| {
            let r = |preset| {
                find(runs, suite_of(preset), &[("phi0", Num(*phi0))]).and_then(|x| rmse(x, *phi0))
            };
            Some(format!(
                "{:.1}",
                r("chevremont2019")?.0 / r("montella2021")?.0
            ))
        })
        .collect();
    w!(
        "\nThe paper's numbers cannot be compared with ours without its definition (they are \
         neither mm/s nor v* nor a percentage of ours), and their order over φ0 is not ours. \
         What both show is that the Chèvremont rheology is much further from the experiments \
         than the present one: ours by a factor {} at φ0 = 0.562, 0.583, 0.592. The present \
         rheology's RMSE is still of the order of the velocity itself for the loosest bed (its \
         surge overshoots the experiment's) and the densest (it creeps earlier than the \
         experiment's).\n",
        ratio.join(", ")
    );
    // Figures 2 and 6.
    w!("## Figures 2 and 6: extremes, and the trigger of the dense beds\n");
    w!(
        "Trigger time (our definition): the first time the surface velocity reaches half of the \
         closed-form steady velocity of the case (v*∞ = {:.4} present, {:.4} Chèvremont), \
         interpolated between output samples; for the experiments, half of their v*∞ = 0.0120 \
         (∞: not reached within the record). Times in s after the tilt; pressures in Pa. The \
         lowest pressure overall is, for most beds, the suction of the bed's elastic swelling at \
         the tilt, in its first tenths of a second. The lowest after {AFTER_TILT} s leaves that \
         transient out: where it falls on the first row after {AFTER_TILT} s, the pressure only \
         recovers from the transient; a later one (the densest bed's) is the suction of \
         dilatancy.\n",
        find(runs, "fig2", &[("phi0", Num(0.562))])
            .map_or(f64::NAN, |x| x.num("steady_u_surf_star")),
        find(runs, "fig6", &[("phi0", Num(0.562))])
            .map_or(f64::NAN, |x| x.num("steady_u_surf_star"))
    );
    w!(
        "| rheology | φ0 | max v* | at t | v* at the end | max p | at t | min p | at t | min p after {AFTER_TILT} s | at t | trigger t | experiment's trigger t |"
    );
    w!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for preset in ["montella2021", "chevremont2019"] {
        for phi0 in [0.562, 0.578, 0.583, 0.592] {
            let Some(run) = find(runs, suite_of(preset), &[("phi0", Num(phi0))]) else {
                continue;
            };
            let mut borrowed = false;
            let half_row = 0.5 * run.case.time.sample_interval;
            let mut show = |f: &dyn Fn(&Run) -> f64, digits: usize, is_row_time: bool| {
                let (mut e, near) = numerical_error(runs, preset, phi0, f);
                borrowed |= near.is_some();
                if is_row_time {
                    e = e.max(half_row);
                }
                with_error(f(run), e, digits)
            };
            let exp_phi = experiment(phi0).map(|e| e.phi0);
            let cells = [
                show(&|x| x.num("u_surf_star_max"), 5, false),
                show(&|x| x.num("t_u_surf_max"), 1, true),
                show(&|x| x.num("u_surf_star_final"), 5, false),
                show(&|x| x.num("p_bottom_max"), 2, false),
                show(&|x| x.num("t_p_bottom_max"), 1, true),
                show(&|x| x.num("p_bottom_min"), 2, false),
                show(&|x| x.num("t_p_bottom_min"), 1, true),
                show(&|x| min_after_tilt(x).0, 2, false),
                show(&|x| min_after_tilt(x).1, 1, true),
                if trigger_time(run).is_nan() {
                    format!("> {} (not reached)", run.num("t_final"))
                } else {
                    show(&trigger_time, 1, false)
                },
            ];
            let exp_trigger = experiment_trigger(phi0, time_scale);
            w!(
                "| {} | {phi0}{} | {} | {} |",
                if preset == "montella2021" {
                    "present"
                } else {
                    "Chèvremont"
                },
                if borrowed { " †" } else { "" },
                cells.join(" | "),
                match exp_phi {
                    None => "–".to_string(),
                    Some(e) if exp_trigger.is_infinite() => format!("∞ (φ0 = {e})"),
                    Some(e) => format!("{exp_trigger:.1} (φ0 = {e})"),
                }
            );
        }
    }
    w!();
    if let (Some(loose), Some(steady)) = (
        find(runs, "fig6", &[("phi0", Num(0.562))]),
        find(runs, "table4", &[("preset", Text("chevremont2019"))]),
    ) && loose.num("p_bottom_max") < 1e-3 * loose.num("p_bottom_min").abs()
    {
        let r6 = loose.case.rheology.resolve();
        let phi = steady
            .series
            .col("phi_mean")
            .last()
            .copied()
            .unwrap_or(f64::NAN);
        let iv = steady
            .series
            .col("iv_mean")
            .last()
            .copied()
            .unwrap_or(f64::NAN);
        w!(
            "**Figure 6 differs from the paper's account, for a reason we have not found.** The \
             paper describes the loose bed with the Chèvremont rheology as surging at once with a \
             velocity overshoot, with pore-pressure peaks about twice those of §3.1. Ours \
             (φ0 = 0.562) never builds a positive pore pressure (max p = {:.2} Pa; min {:.2} Pa at \
             {:.2} s) and has no overshoot (its largest v* is at the end). What our run does: with \
             μs = {} far below tan θ = {:.3} the bed shears at once, and its flowing state is \
             looser than 0.562 (steady φ̄ = {phi:.4}; eq. (2.14) at the steady Ī_v gives {:.4}), so \
             it dilates from the start instead of compacting. Whether the paper's run differs in a \
             setting (its settled start, its time step, its closures) is not established.\n",
            loose.num("p_bottom_max"),
            loose.num("p_bottom_min"),
            loose.num("t_p_bottom_min"),
            r6.mu_s,
            loose.case.physics.slope_deg.to_radians().tan(),
            r6.phi_c / (1.0 + iv.sqrt())
        );
    }
    // (2.14).
    w!("## Steady φ̄ against eq. (2.14)\n");
    w!("| run | φ̄ at the end | Ī_v at the end | φc/(1 + √Ī_v) (2.14) | difference |");
    w!("|---|---|---|---|---|");
    for (name, run) in [
        (
            "table 4, present rheology",
            find(runs, "table4", &[("preset", Text("montella2021"))]),
        ),
        (
            "table 4, Chèvremont rheology",
            find(runs, "table4", &[("preset", Text("chevremont2019"))]),
        ),
        (
            "figure 10, θ = 28°, φ0 = 0.580",
            find(
                runs,
                "fig10",
                &[("slope_deg", Num(28.0)), ("phi0", Num(0.58))],
            ),
        ),
        (
            "figure 10, θ = 30°, φ0 = 0.580",
            find(
                runs,
                "fig10",
                &[("slope_deg", Num(30.0)), ("phi0", Num(0.58))],
            ),
        ),
    ] {
        let Some(run) = run else { continue };
        let last = |c: &str| run.series.col(c).last().copied().unwrap_or(f64::NAN);
        let (phi, iv) = (last("phi_mean"), last("iv_mean"));
        let law = run.case.rheology.resolve().phi_c / (1.0 + iv.sqrt());
        w!(
            "| {name} | {phi:.4} | {iv:.3e} | {law:.4} | {:+.2} % |",
            100.0 * (phi / law - 1.0)
        );
    }
    w!(
        "\nφ̄ and Ī_v are the bed's depth averages (docs/OUTPUTS.md); (2.14) holds pointwise in \
         steady uniform flow, so the difference measures the non-uniformity of the layer near its \
         surface and base, and how far the run is from steady.\n"
    );
    // Figure 12.
    w!("## Figure 12: pore-pressure minimum with eq. (3.5), and I_b, against the slope\n");
    w!(
        "| θ | min p after 1 s, φ0 = 0.555 | φ0 = 0.580 | φ0 = 0.590 | (3.5), φ0 = 0.585, δ = 0 | (3.5), φ0 = 0.592, δ = 0.028 | I_b, φ0 = 0.555 | φ0 = 0.580 | φ0 = 0.590 |"
    );
    w!("|---|---|---|---|---|---|---|---|---|");
    let (p_err, _) = numerical_error(runs, "montella2021", 0.592, &|x| min_after_tilt(x).0);
    let p_rel = p_err
        / find(runs, "fig2", &[("phi0", Num(0.592))])
            .map_or(f64::NAN, |x| min_after_tilt(x).0)
            .abs();
    let material = runs
        .iter()
        .find(|(n, _)| n.starts_with("fig12/"))
        .map(|(_, x)| x.case.clone());
    for slope in [24.0, 26.0, 28.0, 30.0, 32.0] {
        let at = |phi0: f64| {
            find(
                runs,
                "fig12",
                &[("slope_deg", Num(slope)), ("phi0", Num(phi0))],
            )
        };
        let p = |phi0: f64| {
            at(phi0).map_or("–".into(), |x| {
                let p = min_after_tilt(x).0;
                with_error(p, (p * p_rel).abs(), 2)
            })
        };
        let ib = |phi0: f64| {
            at(phi0).map_or("–".into(), |x| format!("{:.2e}", bulk_viscous_number(x)))
        };
        let drop = |phi0: f64, delta: f64| {
            material.as_ref().map_or("–".into(), |c| {
                format!("{:.2}", analytic_drop(c, slope, phi0, delta))
            })
        };
        w!(
            "| {slope}° | {} | {} | {} | {} | {} | {} | {} | {} |",
            p(0.555),
            p(0.580),
            p(0.590),
            drop(0.585, 0.0),
            drop(0.592, 0.028),
            ib(0.555),
            ib(0.580),
            ib(0.590)
        );
    }
    w!(
        "\nPressures in Pa, the lowest after {AFTER_TILT} s (positive: the bed compacts and the \
         pressure never falls below the fluid's after the tilt's transient); ± is the \
         relative numerical error of the 25° dense bed's, applied to each (an estimate). (3.5) \
         is the paper's printed bound with its sign turned to a drop, \
         p = p̃ cos θ (1 − tan θ/(μs + δ)), p̃ = φ0 Δρ |g| h0 cos θ, h0 = M/φ0, at equality: the \
         suction a dense bed needs to hold where tan θ > μs + δ (a positive value: none needed). \
         The Coulomb balance it comes from has one factor cos θ less (docs/MODEL.md §7). I_b \
         (3.6) from the surface velocity at the end of the run and the bed height at the tilt by \
         the half-maximum surface (`h_bed_initial`): the paper's h0 (the highest cell with \
         φ > 0.55) leaves out the top third of the φ0 = 0.555 beds, whose upper part is looser \
         than 0.55. The experimental points of the paper's figure 12 (Pailha & Pouliquen 2009) \
         are not in the repository.\n"
    );
    w!("## Figures\n");
    for (f, what) in [
        (
            "figure2",
            "surface velocity and basal pore pressure, present rheology, with the experiments",
        ),
        ("figure3", "profiles of the dense bed (φ0 = 0.592)"),
        ("figure4", "profiles of the loose bed (φ0 = 0.562)"),
        (
            "figure5",
            "depth-averaged packing; φ̄ against Ī_v with (2.14)",
        ),
        ("figure6", "as figure 2 with the Chèvremont rheology"),
        ("figure7", "K1 sensitivity"),
        (
            "figure8",
            "K2 sensitivity; contact and shear-induced pressure profiles at 100 s",
        ),
        ("figure9", "permeability sensitivity"),
        ("figure10", "slopes 25°, 28°, 30°"),
        (
            "figure11",
            "φ0 = 0.580 at three slopes: φ̄, and φ̄ against Ī_v with (2.14)",
        ),
        (
            "figure12a",
            "pore-pressure minimum against the slope, with (3.5)",
        ),
        ("figure12b", "I_b against the slope"),
        (
            "sedfoam_comparison",
            "ours (250 and 1000 cells) against SedFoam's runs at its tutorial time step",
        ),
    ] {
        w!("- [{f}.png]({f}.png) ([svg]({f}.svg)): {what}.");
    }
    r
}
