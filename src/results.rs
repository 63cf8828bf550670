//! Reading results: a run's outputs (`summary.json`, `timeseries.csv`,
//! `profiles.csv`) and the experiments of Pailha et al. (2008) embedded
//! from `data/pailha2008/`, in the paper's scales.

use std::collections::BTreeMap;
use std::path::Path;

use crate::case::Case;

/// The experiments: (φ0, velocity file, pressure file).
const PAILHA: [(f64, &str, &str); 7] = [
    (
        0.562,
        include_str!("../data/pailha2008/v_t_exp_562.txt"),
        include_str!("../data/pailha2008/p_t_exp_562.txt"),
    ),
    (
        0.568,
        include_str!("../data/pailha2008/v_t_exp_568.txt"),
        include_str!("../data/pailha2008/p_t_exp_568.txt"),
    ),
    (
        0.571,
        include_str!("../data/pailha2008/v_t_exp_571.txt"),
        include_str!("../data/pailha2008/p_t_exp_571.txt"),
    ),
    (
        0.578,
        include_str!("../data/pailha2008/v_t_exp_578.txt"),
        include_str!("../data/pailha2008/p_t_exp_578.txt"),
    ),
    (
        0.584,
        include_str!("../data/pailha2008/v_t_exp_584.txt"),
        include_str!("../data/pailha2008/p_t_exp_584.txt"),
    ),
    (
        0.588,
        include_str!("../data/pailha2008/v_t_exp_588.txt"),
        include_str!("../data/pailha2008/p_t_exp_588.txt"),
    ),
    (
        0.592,
        include_str!("../data/pailha2008/v_t_exp_592.txt"),
        include_str!("../data/pailha2008/p_t_exp_592.txt"),
    ),
];

/// Thickness of the experiments' layer, for their p* [m].
const EXPERIMENT_H0: f64 = 4.9e-3;

/// A CSV file as columns (empty fields are NaN).
#[derive(Clone, Debug, Default)]
pub struct Table {
    pub columns: BTreeMap<String, Vec<f64>>,
}

impl Table {
    pub fn parse(text: &str) -> Table {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let sep = if text.contains('\t') { '\t' } else { ',' };
        let header: Vec<String> = lines
            .next()
            .unwrap_or("")
            .split(sep)
            .map(|h| h.trim().trim_matches('"').to_string())
            .collect();
        let mut columns: Vec<Vec<f64>> = vec![Vec::new(); header.len()];
        for line in lines {
            for (k, field) in line.split(sep).enumerate().take(header.len()) {
                columns[k].push(field.trim().parse().unwrap_or(f64::NAN));
            }
        }
        Table {
            columns: header.into_iter().zip(columns).collect(),
        }
    }

    pub fn col(&self, name: &str) -> &[f64] {
        self.columns.get(name).map_or(&[], |v| v.as_slice())
    }

    /// (x, y) pairs of two columns, scaled.
    pub fn xy(&self, x: &str, sx: f64, y: &str, sy: f64) -> Vec<(f64, f64)> {
        self.col(x)
            .iter()
            .zip(self.col(y))
            .map(|(a, b)| (a * sx, b * sy))
            .collect()
    }
}

/// How far one series of a run is from another's: the convergence measure
/// of a resolution study (docs/CONVERGENCE.md).
#[derive(Clone, Debug, PartialEq)]
pub struct Difference {
    pub column: String,
    /// Samples at times both records hold.
    pub samples: usize,
    /// The largest |a| of the reference series over those samples.
    pub largest: f64,
    /// The largest |a − b| over them, and its time.
    pub difference: f64,
    pub at: f64,
}

impl Difference {
    /// The difference as a fraction of the reference's largest magnitude.
    pub fn relative(&self) -> f64 {
        self.difference / self.largest
    }
}

/// Compares `column` of `b` with that of the reference `a` at the times
/// (column `t`) both hold, equal to 1e-9 of the later one. With `until`,
/// the difference is the largest at those times up to `until` (an early
/// part of the record), still relative to the reference's largest
/// magnitude over all of them. A record with no common time, a missing
/// column or a series that is zero throughout is an error naming it.
pub fn compare(
    a: &Table,
    b: &Table,
    column: &str,
    until: Option<f64>,
) -> Result<Difference, String> {
    if let Some(end) = until.filter(|end| !end.is_finite()) {
        return Err(format!("--until {end} is not a finite time"));
    }
    let (ta, tb) = (a.col("t"), b.col("t"));
    let (ya, yb) = (a.col(column), b.col(column));
    if ya.is_empty() || yb.is_empty() {
        return Err(format!("no column `{column}` in both records"));
    }
    let mut d = Difference {
        column: column.to_string(),
        samples: 0,
        largest: 0.0,
        difference: 0.0,
        at: f64::NAN,
    };
    let (mut k, mut compared) = (0, 0);
    for (i, &t) in ta.iter().enumerate() {
        while k < tb.len() && tb[k] < t - 1e-9 * t.abs().max(tb[k].abs()) {
            k += 1;
        }
        if k == tb.len() {
            break;
        }
        if (tb[k] - t).abs() > 1e-9 * t.abs().max(tb[k].abs()) || !ya[i].is_finite() {
            continue;
        }
        d.samples += 1;
        d.largest = d.largest.max(ya[i].abs());
        if until.is_some_and(|end| t > end + 1e-9 * end.abs()) {
            continue;
        }
        compared += 1;
        let diff = (ya[i] - yb[k]).abs();
        // A value missing from the other record (NaN) is the largest difference.
        if diff.is_nan() || diff > d.difference {
            d.difference = diff;
            d.at = t;
        }
    }
    if d.samples == 0 {
        return Err("the records share no sample time".into());
    }
    if compared == 0 {
        let end = until.unwrap_or(f64::NAN);
        return Err(format!(
            "the records share no sample time up to t = {end} s (the first is later)"
        ));
    }
    if d.largest == 0.0 {
        return Err(format!("`{column}` of the reference is zero throughout"));
    }
    Ok(d)
}

/// The outputs of one run.
#[derive(Clone, Debug)]
pub struct Run {
    /// Its directory.
    pub dir: std::path::PathBuf,
    /// The case as run (`case.resolved.toml`).
    pub case: Case,
    pub summary: serde_json::Value,
    pub series: Table,
    pub profiles: Table,
}

impl Run {
    /// The outputs in `dir` (the message names the file that is missing
    /// or unreadable).
    pub fn load(dir: &Path) -> Result<Run, String> {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))
        };
        let summary = serde_json::from_str(&read("summary.json")?)
            .map_err(|e| format!("{}: {e}", dir.join("summary.json").display()))?;
        let case = Case::parse(
            &read("case.resolved.toml")?,
            &dir.join("case.resolved.toml").display().to_string(),
            "run",
            &[],
        )
        .map_err(|e| e.to_string())?;
        Ok(Run {
            dir: dir.to_path_buf(),
            case,
            summary,
            series: Table::parse(&read("timeseries.csv")?),
            profiles: Table::parse(&read("profiles.csv")?),
        })
    }

    pub fn num(&self, key: &str) -> f64 {
        self.summary[key].as_f64().unwrap_or(f64::NAN)
    }

    /// A time-series column against t*.
    pub fn against_t_star(&self, column: &str) -> Vec<(f64, f64)> {
        self.series.xy("t_star", 1.0, column, 1.0)
    }

    /// The profile at time `t` as (column values × scale, y in mm).
    pub fn profile(&self, t: f64, column: &str, scale: f64) -> Vec<(f64, f64)> {
        self.profile_rows(t)
            .map(|k| {
                (
                    self.profiles.col(column)[k] * scale,
                    self.profiles.col("y")[k] * 1e3,
                )
            })
            .collect()
    }

    /// As [`Run::profile`], in the bed only: the cells whose φ is at least
    /// half of the column's largest at that time (the bed of `h_bed`), for
    /// the grains' fields (above, a nearly empty cell's velocity or
    /// pressure is not the bed's).
    pub fn bed_profile(&self, t: f64, column: &str, scale: f64) -> Vec<(f64, f64)> {
        let phi = self.profiles.col("phi");
        let max = self.profile_rows(t).map(|k| phi[k]).fold(0.0, f64::max);
        self.profile_rows(t)
            .filter(|&k| phi[k] >= 0.5 * max)
            .map(|k| {
                (
                    self.profiles.col(column)[k] * scale,
                    self.profiles.col("y")[k] * 1e3,
                )
            })
            .collect()
    }

    fn profile_rows(&self, t: f64) -> impl Iterator<Item = usize> + '_ {
        let times = self.profiles.col("t");
        (0..times.len()).filter(move |&k| (times[k] - t).abs() < 1e-9)
    }

    /// The profile times available.
    pub fn profile_times(&self) -> Vec<f64> {
        let mut t: Vec<f64> = self.profiles.col("t").to_vec();
        t.dedup();
        t
    }

    /// A time-series column at time `t`, linearly interpolated between
    /// the rows around it (NaN outside the series).
    pub fn interp(&self, t: f64, column: &str) -> f64 {
        let times = self.series.col("t");
        let values = self.series.col(column);
        let Some(k) = times.iter().position(|&s| s >= t) else {
            return f64::NAN;
        };
        if k == 0 {
            return if times[0] == t { values[0] } else { f64::NAN };
        }
        let w = (t - times[k - 1]) / (times[k] - times[k - 1]);
        (1.0 - w) * values[k - 1] + w * values[k]
    }
}

/// One experiment of Pailha et al. (2008), in the paper's scales.
#[derive(Clone, Debug)]
pub struct Experiment {
    pub phi0: f64,
    /// (t*, v*).
    pub velocity: Vec<(f64, f64)>,
    /// (t*, p*), p* = p / (ρf g h0) with the experiments' h0 = 4.9 mm.
    pub pressure: Vec<(f64, f64)>,
}

/// The experiment within 0.002 of φ0, if any (the nearest).
pub fn experiment(phi0: f64) -> Option<Experiment> {
    let (phi, v, p) = PAILHA
        .iter()
        .filter(|(phi, _, _)| (phi - phi0).abs() <= 0.002 + 1e-9)
        .min_by(|a, b| (a.0 - phi0).abs().total_cmp(&(b.0 - phi0).abs()))?;
    let g = 9.81f64;
    let d = 160e-6f64;
    let (ts, vs) = ((d / g).sqrt(), (g * d).sqrt());
    let ps = 1041.0 * g * EXPERIMENT_H0;
    let v = Table::parse(v).xy("time", 1.0 / ts, "velocity", 1e-3 / vs);
    let p = Table::parse(p).xy("time", 1.0 / ts, "pressure", 1.0 / ps);
    Some(Experiment {
        phi0: *phi,
        velocity: v,
        pressure: p,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compare_finds_the_largest_difference_at_common_times() {
        let a = Table::parse("t,u\n0,0\n1,2\n2,-4\n3,1\n");
        // b samples every half second and from t = 1 only; it differs by
        // 0.5 at t = 2 and by 0.25 elsewhere.
        let b = Table::parse("t,u\n1,2.25\n1.5,9\n2,-3.5\n2.5,9\n3,0.75\n");
        let d = compare(&a, &b, "u", None).unwrap();
        assert_eq!(
            (d.samples, d.largest, d.difference, d.at),
            (3, 4.0, 0.5, 2.0)
        );
        assert_eq!(d.relative(), 0.125);
        assert!(compare(&a, &b, "p", None).unwrap_err().contains("`p`"));
        let c = Table::parse("t,u\n7,1\n");
        assert!(
            compare(&a, &c, "u", None)
                .unwrap_err()
                .contains("no sample time")
        );
        // Up to t = 1.5 only the sample at 1 s counts, against the whole
        // record's largest magnitude.
        let early = compare(&a, &b, "u", Some(1.5)).unwrap();
        assert_eq!(
            (early.largest, early.difference, early.at),
            (4.0, 0.25, 1.0)
        );
        assert!(compare(&a, &b, "u", Some(0.5)).is_err());
        assert!(compare(&a, &b, "u", Some(f64::NAN)).is_err());
    }
}
