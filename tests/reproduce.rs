//! `dilatant reproduce montella2021 --quick` end to end: every figure
//! drawn with data and written well-formed, every quantity of the report
//! present, the steady state against the experiment and the closed form,
//! and an unchanged rerun that runs nothing.

mod common;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use dilatant::plot::Mark;
use dilatant::reproduce::{COLUMN_K2, Options, box_jobs, reproduce};
use dilatant::runner::{Status, default_threads};

/// The cells of the report's table row that starts with `| label |`.
fn row<'a>(report: &'a str, label: &str) -> Vec<&'a str> {
    let start = format!("| {label} |");
    let line = report
        .lines()
        .find(|l| l.starts_with(&start))
        .unwrap_or_else(|| panic!("no row `{label}` in the report"));
    line.trim_matches('|').split(" | ").map(str::trim).collect()
}

/// The leading number of a cell such as `0.01187 ± 0.00001`.
fn number(cell: &str) -> f64 {
    cell.split_whitespace()
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("`{cell}` is not a number"))
}

#[test]
fn the_quick_reproduction_draws_every_figure_and_reports_every_quantity() {
    let dir = tempfile::tempdir().unwrap();
    let opts = Options {
        out: dir.path().to_path_buf(),
        threads: default_threads(),
        quick: true,
        progress: false,
        interrupt: Arc::new(AtomicBool::new(false)),
        boxes: false,
    };
    let done = reproduce(&opts).unwrap();
    for r in &done.results {
        assert_eq!(r.status, Status::Finished, "{}", r.name);
    }
    // Every figure of the paper's §3.1–3.4 and the comparison with SedFoam,
    // each curve with points.
    let mut names: Vec<&str> = done.drawn.iter().map(|(n, _)| n.as_str()).collect();
    names.sort_unstable();
    let mut expected = vec![
        "figure2",
        "figure3",
        "figure4",
        "figure5",
        "figure6",
        "figure7",
        "figure8",
        "figure9",
        "figure10",
        "figure11",
        "figure12a",
        "figure12b",
        "sedfoam_comparison",
    ];
    expected.sort_unstable();
    assert_eq!(names, expected);
    for (name, fig) in &done.drawn {
        for panel in &fig.panels {
            assert!(
                !panel.series.is_empty(),
                "{name}: {} has no curve",
                panel.title
            );
            for s in &panel.series {
                let least = if s.mark == Mark::Points { 1 } else { 2 };
                let finite = s
                    .points
                    .iter()
                    .filter(|p| p.0.is_finite() && p.1.is_finite());
                assert!(
                    finite.count() >= least,
                    "{name}: {}: `{:?}` has no points",
                    panel.title,
                    s.label
                );
            }
        }
        // Figures 2, 6 and 7–9 overlay the experiments; 12a the line of (3.5).
        let labels: Vec<String> = fig.panels[0]
            .series
            .iter()
            .filter_map(|s| s.label.clone())
            .collect();
        if ["figure2", "figure6", "figure7", "figure8", "figure9"].contains(&name.as_str()) {
            assert!(
                labels.iter().any(|l| l.starts_with("exp.")),
                "{name}: {labels:?}"
            );
        }
        if name == "figure12a" {
            assert!(labels.iter().any(|l| l.starts_with("(3.5)")), "{labels:?}");
        }
        // Every curve the code meant to draw is there: the runs of each
        // figure (e.g. ours on 250 and 1000 cells and SedFoam's two).
        let least = match name.as_str() {
            "figure2" | "figure6" => 8,
            "figure7" => 10,
            "figure8" | "figure9" => 8,
            "sedfoam_comparison" => 6,
            "figure12a" => 5,
            "figure12b" | "figure5" => 3,
            _ => 1,
        };
        assert!(fig.panels[0].series.len() >= least, "{name}: {labels:?}");
        // The SVG holds a polyline per drawn line.
        let lines: usize = fig
            .panels
            .iter()
            .flat_map(|p| &p.series)
            .filter(|s| s.mark != Mark::Points)
            .count();
        let svg = std::fs::read_to_string(dir.path().join(format!("{name}.svg"))).unwrap();
        let doc = roxmltree::Document::parse(&svg).unwrap();
        let polylines = doc
            .descendants()
            .filter(|n| n.tag_name().name() == "polyline")
            .count();
        assert!(
            polylines >= lines,
            "{name}: {polylines} polylines for {lines} lines"
        );
    }
    assert_eq!(done.figures.len(), 2 * expected.len());
    for f in &done.figures {
        common::assert_figure_file(f);
    }
    // The report: a row per quantity, each with our number.
    let report = std::fs::read_to_string(&done.report).unwrap();
    for label in ["v*∞, present rheology", "v*∞, Chèvremont rheology"] {
        let cells = row(&report, label);
        assert_eq!(cells.len(), 8, "{cells:?}");
        assert!(cells[1].contains(" ± "), "{cells:?}: ours with its error");
        for c in &cells[1..6] {
            if *c != "–" {
                assert!(number(c).is_finite(), "{cells:?}");
            }
        }
    }
    for label in [
        "present, ours",
        "present, paper (unit not stated)",
        "Chèvremont, ours",
        "Chèvremont, paper (unit not stated)",
    ] {
        let cells = row(&report, label);
        assert_eq!(cells.len(), 4, "{cells:?}");
        assert!(!cells.contains(&"–"), "{cells:?}");
    }
    for rheology in ["present", "Chèvremont"] {
        for phi0 in ["0.562", "0.578", "0.583", "0.592"] {
            let line = report
                .lines()
                .find(|l| l.starts_with(&format!("| {rheology} | {phi0}")))
                .unwrap_or_else(|| panic!("no row for {rheology}, {phi0}"));
            let cells: Vec<&str> = line.trim_matches('|').split(" | ").map(str::trim).collect();
            assert_eq!(cells.len(), 13, "{line}");
            // Every number of ours is a number (a trigger time may be "not
            // reached by" the end, the experiment's "∞").
            for c in &cells[2..11] {
                assert!(number(c).is_finite(), "{line}: `{c}`");
            }
            let trigger = cells[11];
            assert!(
                trigger.starts_with("> ") || number(trigger).is_finite(),
                "{line}"
            );
        }
    }
    for label in [
        "table 4, present rheology",
        "table 4, Chèvremont rheology",
        "figure 10, θ = 28°, φ0 = 0.580",
        "figure 10, θ = 30°, φ0 = 0.580",
    ] {
        let cells = row(&report, label);
        assert_eq!(cells.len(), 5);
        for c in &cells[1..4] {
            assert!(number(c).is_finite(), "{cells:?}");
        }
    }
    for slope in ["24°", "26°", "28°", "30°", "32°"] {
        let cells = row(&report, slope);
        assert_eq!(cells.len(), 9, "{cells:?}");
        for c in &cells[1..] {
            assert!(number(c).is_finite(), "{cells:?}");
        }
    }
    for (name, _) in &done.drawn {
        assert!(
            report.contains(&format!("({name}.png)")),
            "{name} not listed"
        );
    }
    // The steady surface velocity of the present rheology at 25°: within
    // 10 % of the experiment's 0.0120 and 2 % of the closed form.
    let steady = row(&report, "v*∞, present rheology");
    let (ours, closed) = (number(steady[1]), number(steady[4]));
    assert!((ours / 0.0120 - 1.0).abs() < 0.10, "{ours} against 0.0120");
    assert!(
        (ours / closed - 1.0).abs() < 0.02,
        "{ours} against {closed}"
    );
    // An unchanged rerun runs nothing and redraws the same report.
    let again = reproduce(&opts).unwrap();
    for r in &again.results {
        assert_eq!(r.status, Status::Unchanged, "{}", r.name);
    }
    assert_eq!(std::fs::read_to_string(&again.report).unwrap(), report);
}

/// `reproduce --box` pairs each box with two columns of the same bed, y
/// mesh and settings, one at the box's K2 and one at K2 = 1 (figure 15).
#[test]
fn each_box_comes_with_its_columns_at_its_own_k2_and_at_one() {
    let runs = std::path::Path::new("runs");
    for quick in [false, true] {
        let boxes = box_jobs(quick, runs).unwrap();
        let phi0: Vec<&str> = boxes.iter().map(|b| b.phi0).collect();
        assert_eq!(phi0, ["0.566", "0.580", "0.592"]);
        for b in &boxes {
            let m = &b.boxed.case.mesh;
            assert!(!m.is_column(), "{}", b.boxed.name);
            assert_eq!(b.boxed.case.bed.phi0, Some(b.phi0.parse().unwrap()));
            assert_eq!(b.boxed.case.dilatancy.k2, 0.01);
            assert_eq!(b.boxed.case.time.end, if quick { 100.0 } else { 800.0 });
            let k2: Vec<f64> = b.columns.iter().map(|c| c.case.dilatancy.k2).collect();
            assert_eq!(k2, [0.01, COLUMN_K2]);
            for c in &b.columns {
                let cm = &c.case.mesh;
                assert!(cm.is_column(), "{}", c.name);
                assert_eq!(
                    (cm.cells_y, cm.height, cm.grading),
                    (m.cells_y, m.height, m.grading)
                );
                assert_eq!(c.case.bed.phi0, b.boxed.case.bed.phi0);
                assert_eq!(c.case.time.end, b.boxed.case.time.end);
                assert_ne!(c.dir, b.boxed.dir);
            }
        }
    }
}
