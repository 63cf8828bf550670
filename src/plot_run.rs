//! `dilatant plot DIR`: the figures of one run (its time series and its
//! profiles, with the experiment of its φ0 overlaid if there is one) or of
//! a sweep (the varied parameter against the key scalars, and the time
//! series of every point).

use std::path::{Path, PathBuf};

use crate::plot::{self, Arrow, FieldMap, Figure, INK, Legend, Mark, Panel, Series};
use crate::results::{Run, Table, experiment};
use crate::vtk;

/// Why a directory could not be plotted.
#[derive(Debug)]
pub enum PlotError {
    /// Not a run or sweep directory, or its outputs are unreadable.
    Input(String),
    /// A figure could not be written.
    Io(String),
}

/// Plots `dir` (a run's or a sweep's directory) into `out`; a box's probe
/// panels also draw the runs in `with`. Returns the files written.
pub fn plot_dir(dir: &Path, out: &Path, with: &[PathBuf]) -> Result<Vec<PathBuf>, PlotError> {
    let sweep = dir.join("sweep.csv");
    let is_sweep = sweep.is_file();
    if !is_sweep && !dir.join("summary.json").is_file() {
        return Err(PlotError::Input(format!(
            "{} holds neither a run's outputs (summary.json) nor a sweep's (sweep.csv)",
            dir.display()
        )));
    }
    std::fs::create_dir_all(out).map_err(|e| PlotError::Io(format!("{}: {e}", out.display())))?;
    let figures = if is_sweep {
        let text = std::fs::read_to_string(&sweep)
            .map_err(|e| PlotError::Input(format!("{}: {e}", sweep.display())))?;
        sweep_figures(dir, &text)?
    } else {
        let run = Run::load(dir).map_err(PlotError::Input)?;
        let mut figures = run_figures(&run, &run_label(&run));
        if !run.case.mesh.is_column() {
            let others = with
                .iter()
                .map(|d| Run::load(d).map_err(PlotError::Input))
                .collect::<Result<Vec<Run>, PlotError>>()?;
            figures.extend(box_figures(&run, &others)?);
        }
        figures
    };
    let mut files = Vec::new();
    for (name, fig) in figures {
        files.extend(plot::save(&fig, &out.join(name)).map_err(PlotError::Io)?);
    }
    Ok(files)
}

fn run_label(run: &Run) -> String {
    run.summary["name"].as_str().unwrap_or("run").to_string()
}

fn series(label: String, points: Vec<(f64, f64)>, k: usize, n: usize, mark: Mark) -> Series {
    Series {
        label: Some(label),
        points,
        color: plot::sequential(k, n),
        mark,
    }
}

/// The time series (v* linear and log, p*, φ̄ and h_bed) and the profiles.
fn run_figures(run: &Run, label: &str) -> Vec<(String, Figure)> {
    // The experiments are at 25°: overlaid on runs at that slope only.
    let phi0 = run.num("phi0");
    let exp = ((run.case.physics.slope_deg - 25.0).abs() < 1e-9)
        .then(|| experiment(phi0))
        .flatten();
    let panel = |title: &str, y: &str| Panel {
        title: title.into(),
        x_label: "t* = t / √(d/g)".into(),
        y_label: y.into(),
        ..Panel::default()
    };
    let ours = |column: &str| Series {
        label: Some(label.to_string()),
        points: run.against_t_star(column),
        color: plot::PALETTE[0],
        mark: Mark::Line,
    };
    let theirs = |points: &[(f64, f64)]| {
        exp.as_ref().map(|e| Series {
            label: Some(format!("experiment φ0 = {}", e.phi0)),
            points: points.to_vec(),
            color: INK,
            mark: Mark::Points,
        })
    };
    let mut v = panel("(a) surface velocity", "v* = u_surf / √(g d)");
    v.legend = Legend::UpperLeft;
    v.series.push(ours("u_surf_star"));
    let mut v_log = panel("(b) surface velocity, log scale", "v*");
    v_log.log_y = true;
    v_log.legend = Legend::LowerRight;
    v_log.series.push(ours("u_surf_star"));
    let mut p = panel("(c) basal excess pore pressure", "p* = p / (ρf g h0)");
    p.legend = Legend::LowerRight;
    p.series.push(ours("p_bottom_star"));
    if let Some(e) = &exp {
        v.series.extend(theirs(&e.velocity));
        v_log.series.extend(theirs(&e.velocity));
        p.series.extend(theirs(&e.pressure));
    }
    let mut phi = panel("(d) mean packing below the surface", "φ̄");
    phi.series.push(ours("phi_mean"));
    let mut h = panel("(e) bed height", "h_bed [mm]");
    h.series.push(Series {
        points: run.series.xy("t_star", 1.0, "h_bed", 1e3),
        ..ours("h_bed")
    });
    let mut iv = panel("(f) viscous number of the bed", "Ī_v");
    iv.log_y = true;
    iv.series.push(ours("iv_mean"));
    let timeseries = Figure {
        panels: vec![v, v_log, p, phi, h, iv],
        columns: 2,
        panel_size: (560, 400),
    };
    let profiles = Figure {
        panels: profile_panels(run, &run.profile_times(), &PROFILE_FIELDS, ""),
        columns: 2,
        panel_size: (560, 460),
    };
    vec![
        ("timeseries".into(), timeseries),
        ("profiles".into(), profiles),
    ]
}

/// Frames of a box's fields drawn by [`box_figures`].
const BOX_FRAMES: usize = 4;

/// Arrows along x in a field map.
const ARROWS_X: usize = 40;

/// The figures of a box (paper figures 13–17): the packing with the
/// mixture velocity and the pore pressure at up to [`BOX_FRAMES`] times
/// (`box_fields`); the bed along the slope, the upper front and the
/// probe (`box_slope`).
fn box_figures(run: &Run, others: &[Run]) -> Result<Vec<(String, Figure)>, PlotError> {
    let input = |path: &Path, e: &dyn std::fmt::Display| {
        PlotError::Input(format!("{}: {e}", path.display()))
    };
    let pvd = run.dir.join("fields.pvd");
    let entries =
        vtk::read_collection(&std::fs::read_to_string(&pvd).map_err(|e| input(&pvd, &e))?);
    // Evenly spread over the frames written, the last one included.
    let n = entries.len();
    let mut picks: Vec<usize> = (0..BOX_FRAMES.min(n))
        .map(|k| {
            if BOX_FRAMES.min(n) == 1 {
                n - 1
            } else {
                (k * (n - 1)) / (BOX_FRAMES.min(n) - 1)
            }
        })
        .collect();
    picks.dedup();
    let mut frames = Vec::new();
    for k in picks {
        let path = run.dir.join(&entries[k].1);
        let bytes = std::fs::read(&path).map_err(|e| input(&path, &e))?;
        frames.push(vtk::read_rectilinear(&bytes).map_err(|e| input(&path, &e))?);
    }
    let h0 = run.num("h0");
    let top = (4.0 * h0).min(run.case.mesh.height);
    // One pressure scale for every frame: the largest |p| in the view.
    let in_view = |f: &vtk::Frame, k: usize| f.y_faces[k / f.nx()] < top;
    let p_big = frames
        .iter()
        .flat_map(|f| {
            let p = f.component("p", 0).unwrap_or_default();
            (0..p.len())
                .filter(|&k| in_view(f, k))
                .map(move |k| p[k].abs())
        })
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max)
        .max(1e-12);
    // The packing from just below the surface threshold to random close
    // packing: the bed's variations, not the fluid's zero, take the scale.
    let (phi_lo, phi_max) = (run.case.bed.phi_top - 0.05, run.case.contact.phi_rcp);
    let mut panels = Vec::new();
    for f in &frames {
        let (phi, p) = (
            f.component("phi", 0).unwrap_or_default(),
            f.component("p", 0).unwrap_or_default(),
        );
        let y_mm: Vec<f64> = f.y_faces.iter().map(|y| y * 1e3).collect();
        let (arrows, u_big) = mixture_arrows(f, top);
        let frame_panel = |title: String, values: Vec<f64>, range, diverging, arrows| Panel {
            title,
            x_label: "x [m] (down the slope)".into(),
            y_label: "y [mm]".into(),
            x_range: Some((f.x_faces[0], f.x_faces[f.nx()])),
            y_range: Some((0.0, top * 1e3)),
            legend: Legend::Hidden,
            map: Some(FieldMap {
                x_faces: f.x_faces.clone(),
                y_faces: y_mm.clone(),
                values,
                range,
                diverging,
                arrows,
            }),
            ..Panel::default()
        };
        panels.push(frame_panel(
            format!(
                "φ ({} dark … {phi_max} light) at t = {} s; arrows φu^s + (1−φ)u^f, longest {} mm/s",
                plot::tick(phi_lo),
                plot::tick(f.t),
                plot::tick(u_big * 1e3)
            ),
            phi,
            (phi_lo, phi_max),
            false,
            arrows,
        ));
        panels.push(frame_panel(
            format!(
                "p at t = {} s (blue −{} … red +{} Pa)",
                plot::tick(f.t),
                plot::tick(p_big),
                plot::tick(p_big)
            ),
            p,
            (-p_big, p_big),
            true,
            Vec::new(),
        ));
    }
    let fields = Figure {
        panels,
        columns: 2,
        panel_size: (900, 300),
    };
    let slope_path = run.dir.join("slope.csv");
    let fronts_path = run.dir.join("fronts.csv");
    let slope =
        Table::parse(&std::fs::read_to_string(&slope_path).map_err(|e| input(&slope_path, &e))?);
    let fronts =
        Table::parse(&std::fs::read_to_string(&fronts_path).map_err(|e| input(&fronts_path, &e))?);
    Ok(vec![
        ("box_fields".into(), fields),
        (
            "box_slope".into(),
            slope_figure(run, others, &slope, &fronts),
        ),
    ])
}

/// Mixture-velocity arrows of frame `f` below `top`: about [`ARROWS_X`]
/// along x and six rows up to `top`, their pixel vectors parallel to the
/// velocity (x and y pixel scales differ); and the largest speed drawn.
fn mixture_arrows(f: &vtk::Frame, top: f64) -> (Vec<Arrow>, f64) {
    let (nx, ny) = (f.nx(), f.ny());
    let (ux, uy) = (
        f.component("u_mixture", 0).unwrap_or_default(),
        f.component("u_mixture", 1).unwrap_or_default(),
    );
    if ux.len() != nx * ny {
        return (Vec::new(), 0.0);
    }
    let length = f.x_faces[nx] - f.x_faces[0];
    let centre = |faces: &[f64], i: usize| 0.5 * (faces[i] + faces[i + 1]);
    // Anchors evenly spaced in x and y; each takes its nearest cell.
    let nearest = |faces: &[f64], v: f64| {
        (0..faces.len() - 1)
            .min_by(|&a, &b| {
                (centre(faces, a) - v)
                    .abs()
                    .total_cmp(&(centre(faces, b) - v).abs())
            })
            .unwrap_or(0)
    };
    let mut cells = Vec::new();
    for a in 0..ARROWS_X {
        let x = f.x_faces[0] + (a as f64 + 0.5) * length / ARROWS_X as f64;
        for b in 0..6 {
            let y = (b as f64 + 0.5) * top / 6.0;
            cells.push((nearest(&f.x_faces, x), nearest(&f.y_faces, y)));
        }
    }
    let big = cells
        .iter()
        .map(|&(i, j)| ux[j * nx + i].hypot(uy[j * nx + i]))
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    if big == 0.0 {
        return (Vec::new(), 0.0);
    }
    // The longest arrow: 0.8 of the anchor spacing along x. A panel is
    // about 900 × 300 px with the axes spanning `length` and `top`.
    let (px_x, px_y) = (800.0 / length, 220.0 / (top * 1e3));
    let scale = 0.8 * 800.0 / ARROWS_X as f64 / big;
    let arrows = cells
        .iter()
        .map(|&(i, j)| {
            let (x, y) = (centre(&f.x_faces, i), centre(&f.y_faces, j) * 1e3);
            let (u, v) = (ux[j * nx + i], uy[j * nx + i]);
            let (dx, dy) = (u * scale / px_x, v * scale / px_y);
            ((x - 0.5 * dx, y - 0.5 * dy), (x + 0.5 * dx, y + 0.5 * dy))
        })
        .filter(|(a, b)| a.0.is_finite() && b.0.is_finite() && a.1.is_finite() && b.1.is_finite())
        .collect();
    (arrows, big)
}

/// The bed along the slope (h_bed and u_surf of every x-column at each
/// time of `slope.csv`), the upper front, and the probe (paper figure 15),
/// with the probes of the `others` runs (dashed).
fn slope_figure(run: &Run, others: &[Run], slope: &Table, fronts: &Table) -> Figure {
    let times = {
        let mut t: Vec<f64> = slope.col("t").to_vec();
        t.dedup();
        t
    };
    let along = |column: &str, scale: f64| -> Vec<Series> {
        times
            .iter()
            .enumerate()
            .map(|(k, &t)| {
                let points = slope
                    .col("t")
                    .iter()
                    .zip(slope.col("x"))
                    .zip(slope.col(column))
                    .filter(|((a, _), _)| **a == t)
                    .map(|((_, x), v)| (*x, v * scale))
                    .collect();
                series(
                    format!("t = {} s", plot::tick(t)),
                    points,
                    k,
                    times.len(),
                    Mark::Line,
                )
            })
            .collect()
    };
    let mut h = Panel {
        title: "(a) bed height along the slope".into(),
        x_label: "x [m]".into(),
        y_label: "h_bed [mm]".into(),
        legend: Legend::LowerRight,
        series: along("h_bed", 1e3),
        ..Panel::default()
    };
    if times.len() > 8 {
        h.legend = Legend::Hidden;
    }
    let u = Panel {
        title: "(b) surface velocity along the slope".into(),
        x_label: "x [m]".into(),
        y_label: "u_surf [mm/s]".into(),
        legend: Legend::Hidden,
        series: along("u_surf", 1e3),
        ..Panel::default()
    };
    let front = Panel {
        title: "(c) upper front: distance from the upper wall".into(),
        x_label: "t [s]".into(),
        y_label: "x_front [mm]".into(),
        legend: Legend::Hidden,
        series: vec![series(
            "front".into(),
            fronts.xy("t", 1.0, "x_front", 1e3),
            0,
            1,
            Mark::Line,
        )],
        ..Panel::default()
    };
    // The probe in the experiment's units, with the experiment of the
    // run's φ0 (at 25°) overlaid.
    let exp = ((run.case.physics.slope_deg - 25.0).abs() < 1e-9)
        .then(|| experiment(run.num("phi0")))
        .flatten();
    // Other runs in their own scales: p* uses each run's own h0.
    let probe =
        |title: &str, column: &str, unit: &str, y: &str, measured: Option<&[(f64, f64)]>| {
            let n = 1 + others.len();
            let mut s = vec![series(
                format!(
                    "{} (K2 = {})",
                    run_label(run),
                    plot::tick(run.case.dilatancy.k2)
                ),
                run.series.xy("t_star", 1.0, column, 1.0 / run.num(unit)),
                0,
                n,
                Mark::Line,
            )];
            for (k, o) in others.iter().enumerate() {
                let dir = o.dir.file_name().map(|d| d.to_string_lossy().into_owned());
                s.push(series(
                    format!(
                        "{} (K2 = {})",
                        dir.unwrap_or_else(|| run_label(o)),
                        plot::tick(o.case.dilatancy.k2)
                    ),
                    o.series.xy("t_star", 1.0, column, 1.0 / o.num(unit)),
                    k + 1,
                    n,
                    Mark::Dashed,
                ));
            }
            if let (Some(points), Some(e)) = (measured, &exp) {
                s.push(Series {
                    label: Some(format!("experiment φ0 = {}", e.phi0)),
                    points: points.to_vec(),
                    color: INK,
                    mark: Mark::Points,
                });
            }
            Panel {
                title: title.into(),
                x_label: "t* = t / √(d/g)".into(),
                y_label: y.into(),
                legend: Legend::LowerRight,
                series: s,
                ..Panel::default()
            }
        };
    Figure {
        panels: vec![
            h,
            u,
            front,
            probe(
                "(d) probe: u^s_x 0.5 mm below the initial surface, mid-length",
                "u_probe",
                "velocity_scale",
                "u_probe / √(g d)",
                exp.as_ref().map(|e| e.velocity.as_slice()),
            ),
            probe(
                "(e) probe: pore pressure at the bottom minus above the bed",
                "p_probe",
                "pressure_scale",
                "p_probe / (ρf g h0)",
                exp.as_ref().map(|e| e.pressure.as_slice()),
            ),
        ],
        columns: 2,
        panel_size: (560, 400),
    }
}

/// A profile field: (panel title, `profiles.csv` column, scale, axis label).
pub type Field = (&'static str, &'static str, f64, &'static str);

/// The fields `plot` draws; the paper's figures 3 and 4 are the first four.
pub const PROFILE_FIELDS: [Field; 6] = [
    ("(a) packing", "phi", 1.0, "φ"),
    ("(b) grain velocity", "us_x", 1e3, "u^s_x [mm/s]"),
    (
        "(c) excess particle pressure",
        "p_particle_excess",
        1.0,
        "P − φ Δρ g cos θ (h_bed − y) [Pa]",
    ),
    ("(d) excess pore pressure", "p", 1.0, "p [Pa]"),
    ("(e) contact pressure", "p_contact", 1.0, "P_c [Pa]"),
    ("(f) shear-induced pressure", "p_shear", 1.0, "P_s [Pa]"),
];

/// Lower end of the φ axis of profiles: a partly filled surface cell would
/// squash it.
const PHI_AXIS_MIN: f64 = 0.53;

/// A panel per field with the run's profile at each of `times` (those it
/// has); the grains' fields in the bed only (φ at least half the column's
/// largest), the pore pressure over the column.
pub fn profile_panels(run: &Run, times: &[f64], fields: &[Field], suffix: &str) -> Vec<Panel> {
    let available = run.profile_times();
    let times: Vec<f64> = times
        .iter()
        .filter_map(|t| available.iter().copied().find(|a| (a - t).abs() < 1e-9))
        .collect();
    let mut panels = Vec::new();
    for &(title, column, scale, x) in fields {
        let mut panel = Panel {
            title: format!("{title}{suffix}"),
            x_label: x.into(),
            y_label: "y [mm]".into(),
            legend: Legend::UpperRight,
            ..Panel::default()
        };
        for (k, t) in times.iter().enumerate() {
            let points = match column {
                "p" => run.profile(*t, column, scale),
                "phi" => run
                    .bed_profile(*t, column, scale)
                    .into_iter()
                    .filter(|p| p.0 >= PHI_AXIS_MIN)
                    .collect(),
                _ => run.bed_profile(*t, column, scale),
            };
            let t_star = t / run.num("time_scale");
            panel.series.push(series(
                format!("t* = {} ({} s)", plot::tick(t_star), plot::tick(*t)),
                points,
                k,
                times.len(),
                Mark::Line,
            ));
        }
        panels.push(panel);
    }
    panels
}
/// The scalars of `sweep.csv` drawn against the varied parameter.
const KEY_SCALARS: [(&str, &str); 6] = [
    ("u_surf_star_final", "v* at the end"),
    ("u_surf_star_max", "largest v*"),
    ("steady_u_surf_star", "steady v*, closed form"),
    ("p_bottom_min", "min p_bottom [Pa]"),
    ("p_bottom_max", "max p_bottom [Pa]"),
    ("t_p_bottom_min", "time of min p_bottom [s]"),
];

/// A sweep: each key scalar against the first varied key (one curve per
/// combination of the others), and the time series of every point.
fn sweep_figures(dir: &Path, text: &str) -> Result<Vec<(String, Figure)>, PlotError> {
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| PlotError::Input(format!("sweep.csv: {e}")))?
        .iter()
        .map(String::from)
        .collect();
    let status = header.iter().position(|h| h == "status").ok_or_else(|| {
        PlotError::Input("sweep.csv has no `status` column: not a sweep table".into())
    })?;
    let keys: Vec<String> = header[1..status].to_vec();
    let rows: Vec<Vec<String>> = reader
        .records()
        .map(|r| r.map(|r| r.iter().map(String::from).collect()))
        .collect::<Result<_, _>>()
        .map_err(|e| PlotError::Input(format!("sweep.csv: {e}")))?;
    if keys.is_empty() || rows.is_empty() {
        return Err(PlotError::Input(
            "sweep.csv has no varied key or no point".into(),
        ));
    }
    let column = |name: &str| header.iter().position(|h| h == name);
    // x: the first varied key, numeric if every value is (else the point's
    // index); curves: the combinations of the other keys.
    let numeric = rows.iter().all(|r| r[1].parse::<f64>().is_ok());
    let x_of = |k: usize, r: &[String]| {
        if numeric {
            r[1].parse::<f64>().unwrap_or(f64::NAN)
        } else {
            k as f64
        }
    };
    let mut groups: Vec<String> = Vec::new();
    for r in &rows {
        let g = group_label(&keys, r);
        if !groups.contains(&g) {
            groups.push(g);
        }
    }
    let x_label = if numeric {
        keys[0].clone()
    } else {
        format!("point index ({})", keys[0])
    };
    let mut panels = Vec::new();
    for (scalar, title) in KEY_SCALARS {
        let Some(c) = column(scalar) else { continue };
        let mut panel = Panel {
            title: title.into(),
            x_label: x_label.clone(),
            y_label: scalar.into(),
            ..Panel::default()
        };
        for (g, group) in groups.iter().enumerate() {
            let mut points: Vec<(f64, f64)> = rows
                .iter()
                .enumerate()
                .filter(|(_, r)| group_label(&keys, r) == *group)
                .map(|(k, r)| (x_of(k, r), r[c].parse().unwrap_or(f64::NAN)))
                .collect();
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            panel.series.push(Series {
                label: (!group.is_empty()).then(|| group.clone()),
                points,
                color: plot::sequential(g, groups.len()),
                mark: Mark::Points,
            });
        }
        panels.push(panel);
    }
    let scalars = Figure {
        panels,
        columns: 3,
        panel_size: (480, 380),
    };
    let mut v = Panel {
        title: "(a) surface velocity of every point".into(),
        x_label: "t*".into(),
        y_label: "v*".into(),
        legend: Legend::UpperLeft,
        ..Panel::default()
    };
    let mut p = Panel {
        title: "(b) basal excess pore pressure".into(),
        x_label: "t*".into(),
        y_label: "p*".into(),
        legend: Legend::LowerRight,
        ..Panel::default()
    };
    for (k, r) in rows.iter().enumerate() {
        let Ok(run) = Run::load(&dir.join(&r[0])) else {
            continue;
        };
        v.series.push(series(
            r[0].clone(),
            run.against_t_star("u_surf_star"),
            k,
            rows.len(),
            Mark::Line,
        ));
        p.series.push(series(
            r[0].clone(),
            run.against_t_star("p_bottom_star"),
            k,
            rows.len(),
            Mark::Line,
        ));
    }
    let series_fig = Figure {
        panels: vec![v, p],
        columns: 2,
        panel_size: (640, 460),
    };
    Ok(vec![
        ("sweep_scalars".into(), scalars),
        ("sweep_timeseries".into(), series_fig),
    ])
}

/// The values of the varied keys after the first, as a label.
fn group_label(keys: &[String], row: &[String]) -> String {
    keys.iter()
        .enumerate()
        .skip(1)
        .map(|(i, k)| format!("{} = {}", k.rsplit('.').next().unwrap_or(k), row[1 + i]))
        .collect::<Vec<_>>()
        .join(", ")
}
