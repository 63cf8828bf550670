//! The bump on a box's bed surface ahead of the thinning from the upper
//! wall (docs/CONVERGENCE.md, "What parts the boxes late in the record"):
//! for each run directory and time, the highest bed in 0.15 m < x < 0.7 m
//! of `slope.csv`, its height above the bed at x = 0.7 m and its surface
//! velocity.
//! `cargo run --release --example bed_bump -- RUN_DIR... [--times 500,600,700]`.

use std::collections::BTreeMap;
use std::path::Path;

/// The rows of `slope.csv` by time (in ms, to key exactly): (x, h_bed, u_surf).
type Series = BTreeMap<i64, Vec<(f64, f64, f64)>>;

fn read(dir: &Path) -> Result<Series, String> {
    let path = dir.join("slope.csv");
    let mut reader =
        csv::Reader::from_path(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Series::new();
    for row in reader.records() {
        let row = row.map_err(|e| format!("{}: {e}", path.display()))?;
        // An empty field is a column without a bed (no h_bed, u_surf).
        let value = |k: usize| -> Result<Option<f64>, String> {
            match row.get(k) {
                Some("") => Ok(None),
                Some(v) => v
                    .parse()
                    .map(Some)
                    .map_err(|_| format!("{}: column {k} of {row:?}", path.display())),
                None => Err(format!("{}: no column {k} in {row:?}", path.display())),
            }
        };
        let (Some(t), Some(x)) = (value(0)?, value(1)?) else {
            return Err(format!("{}: a row without t or x", path.display()));
        };
        if let (Some(h), Some(u)) = (value(2)?, value(3)?) {
            out.entry((t * 1e3).round() as i64)
                .or_default()
                .push((x, h, u));
        }
    }
    Ok(out)
}

fn main() {
    let mut dirs = Vec::new();
    let mut times = vec![500.0, 600.0, 700.0];
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--times" {
            let list = args.next().expect("--times T1,T2,...");
            times = list
                .split(',')
                .map(|t| t.parse().expect("a time in s"))
                .collect();
        } else {
            dirs.push(a);
        }
    }
    if dirs.is_empty() {
        eprintln!("usage: bed_bump RUN_DIR... [--times T1,T2,...]");
        std::process::exit(2);
    }
    println!("run\tt [s]\tx_peak [m]\th_peak - h(0.7 m) [mm]\tu_surf at the peak [m/s]");
    for dir in &dirs {
        let series = match read(Path::new(dir)) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        };
        for &t in &times {
            let Some(rows) = series.get(&((t * 1e3_f64).round() as i64)) else {
                println!("{dir}\t{t}\t(no row at this time)");
                continue;
            };
            let peak = rows
                .iter()
                .filter(|r| r.0 > 0.15 && r.0 < 0.7)
                .max_by(|a, b| a.1.total_cmp(&b.1));
            let ahead = rows
                .iter()
                .min_by(|a, b| (a.0 - 0.7).abs().total_cmp(&(b.0 - 0.7).abs()));
            match (peak, ahead) {
                (Some(p), Some(a)) => println!(
                    "{dir}\t{t}\t{:.3}\t{:+.3}\t{:.3e}",
                    p.0,
                    (p.1 - a.1) * 1e3,
                    p.2
                ),
                _ => println!("{dir}\t{t}\t(no column in 0.15-0.7 m)"),
            }
        }
    }
}
