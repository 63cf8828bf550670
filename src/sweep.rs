//! Sweeps: a base case and lists of values for some of its keys, expanded
//! into the points of a parameter study.
//!
//! A sweep is data: a `[sweep]` table in a case file (every other table is
//! the base case),
//!
//! ```toml
//! [sweep]
//! mode = "product"             # or "zip": the lists side by side
//! "physics.slope_deg" = [25, 28, 30]
//! "bed.phi0" = [0.562, 0.592]
//! ```
//!
//! or the same from the command line (`dilatant sweep CASE.toml --vary
//! physics.slope_deg=25,28,30`). Each point is the base case with one
//! `--set` per varied key, and is named from its values
//! (`slope_deg=28@phi0=0.562`).

use std::collections::BTreeSet;
use std::path::Path;

use crate::case::{Case, sanitise_name};
use crate::runner::{Job, JobResult, Status};

/// How the value lists combine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Every combination (the first key varies slowest).
    Product,
    /// The i-th value of every list together (the lists have one length).
    Zip,
}

/// A sweep over keys of a base case.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    pub mode: Mode,
    /// (dotted key, its values as TOML text), in order.
    pub axes: Vec<(String, Vec<String>)>,
}

/// One point of a sweep.
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// Directory name, from the values (one sanitised path component).
    pub name: String,
    /// (dotted key, value as TOML text) of every varied key.
    pub values: Vec<(String, String)>,
}

impl Point {
    /// The point's overrides, `key=value`.
    pub fn sets(&self) -> Vec<String> {
        self.values
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect()
    }
}

impl Sweep {
    /// The sweep of `--vary KEY=V1,V2,...` items.
    pub fn from_args(vary: &[String], zip: bool) -> Result<Sweep, String> {
        let mut axes = Vec::new();
        for item in vary {
            let Some((key, values)) = item.split_once('=') else {
                return Err(format!("--vary `{item}`: expected KEY=V1,V2,..."));
            };
            let values: Vec<String> = values
                .split(',')
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty())
                .collect();
            axes.push((key.trim().to_string(), values));
        }
        let s = Sweep {
            mode: if zip { Mode::Zip } else { Mode::Product },
            axes,
        };
        s.check()?;
        Ok(s)
    }

    /// The `[sweep]` table of a parsed case file.
    pub fn from_table(table: &toml::Table) -> Result<Sweep, String> {
        let mut mode = Mode::Product;
        let mut axes = Vec::new();
        for (key, value) in table {
            if key == "mode" {
                mode = match value.as_str() {
                    Some("product") => Mode::Product,
                    Some("zip") => Mode::Zip,
                    _ => {
                        return Err(format!(
                            "`sweep.mode`: {value} is not a mode: valid \"product\" or \"zip\""
                        ));
                    }
                };
                continue;
            }
            let Some(list) = value.as_array() else {
                return Err(format!(
                    "`sweep.\"{key}\"`: {value} is not a list of values, e.g. [25, 28, 30]"
                ));
            };
            axes.push((key.clone(), list.iter().map(value_text).collect()));
        }
        let s = Sweep { mode, axes };
        s.check()?;
        Ok(s)
    }

    /// Checks the sweep: keys varied once, non-empty lists, equal lengths
    /// for a zip, no two points with one name.
    pub fn check(&self) -> Result<(), String> {
        if self.axes.is_empty() {
            return Err("the sweep varies no key".into());
        }
        for (key, values) in &self.axes {
            if values.is_empty() {
                return Err(format!("the sweep over `{key}` has no values"));
            }
            if self.axes.iter().filter(|(k, _)| k == key).count() > 1 {
                return Err(format!("the sweep varies `{key}` twice"));
            }
        }
        if self.mode == Mode::Zip {
            let n = self.axes[0].1.len();
            if let Some((key, values)) = self.axes.iter().find(|(_, v)| v.len() != n) {
                return Err(format!(
                    "a zip sweep needs lists of one length: `{}` has {n} values, `{key}` {}",
                    self.axes[0].0,
                    values.len()
                ));
            }
        }
        let names: Vec<String> = self.points().into_iter().map(|p| p.name).collect();
        if let Some(name) = names
            .iter()
            .find(|n| names.iter().filter(|m| m == n).count() > 1)
        {
            return Err(format!(
                "two points of the sweep are both `{name}`: a value repeats in a list"
            ));
        }
        Ok(())
    }

    /// The points, in order (product: the first key slowest).
    pub fn points(&self) -> Vec<Point> {
        let combos: Vec<Vec<usize>> = match self.mode {
            Mode::Zip => (0..self.axes[0].1.len())
                .map(|i| vec![i; self.axes.len()])
                .collect(),
            Mode::Product => {
                let mut out = vec![Vec::new()];
                for (_, values) in &self.axes {
                    out = out
                        .into_iter()
                        .flat_map(|prefix| {
                            (0..values.len()).map(move |i| {
                                let mut p = prefix.clone();
                                p.push(i);
                                p
                            })
                        })
                        .collect();
                }
                out
            }
        };
        combos
            .into_iter()
            .map(|idx| {
                let values: Vec<(String, String)> = self
                    .axes
                    .iter()
                    .zip(&idx)
                    .map(|((k, vs), &i)| (k.clone(), vs[i].clone()))
                    .collect();
                let name = values
                    .iter()
                    .map(|(k, v)| {
                        let leaf = k.rsplit('.').next().unwrap_or(k);
                        format!("{leaf}={}", v.trim_matches('"'))
                    })
                    .collect::<Vec<_>>()
                    .join("@");
                Point {
                    name: sanitise_name(&name),
                    values,
                }
            })
            .collect()
    }
}

/// The jobs of a sweep: every point of `sweep` applied to the base case
/// (then `set`), into `out/<point name>`. Every point's case is validated
/// before any runs; the errors of all invalid points are returned together.
pub fn jobs(
    base: &str,
    origin: &str,
    stem: &str,
    sweep: &Sweep,
    set: &[String],
    out: &Path,
) -> Result<Vec<(Point, Job)>, String> {
    let mut jobs = Vec::new();
    let mut errors = Vec::new();
    for point in sweep.points() {
        let mut sets = point.sets();
        sets.extend(set.iter().cloned());
        match Case::parse(base, origin, stem, &sets) {
            Ok(case) => {
                let dir = out.join(&point.name);
                let name = point.name.clone();
                jobs.push((point, Job { name, case, dir }));
            }
            Err(e) => errors.push(format!("point {}: {e}", point.name)),
        }
    }
    if errors.is_empty() {
        Ok(jobs)
    } else {
        Err(errors.join("\n"))
    }
}

/// The summary fields left out of `sweep.csv`: it differs between runs of
/// the same case.
const TIMING_FIELDS: [&str; 4] = [
    "wall_seconds",
    "assembly_seconds",
    "linear_seconds",
    "factorisation_seconds",
];

/// `sweep.csv`: a row per point, with the point's name, its varied values
/// (columns named by the dotted keys), `status` and `message` (from its
/// `summary.json`, or the runner's message where the run left none), and
/// every other scalar of its `summary.json` but the timing, by key.
pub fn table_csv(sweep: &Sweep, jobs: &[(Point, Job)], results: &[JobResult]) -> Vec<u8> {
    let summaries: Vec<Option<serde_json::Map<String, serde_json::Value>>> = jobs
        .iter()
        .map(|(_, job)| match crate::runner::summary_of(job)? {
            serde_json::Value::Object(m) => Some(m),
            _ => None,
        })
        .collect();
    let mut keys: BTreeSet<&str> = BTreeSet::new();
    for m in summaries.iter().flatten() {
        for (k, v) in m {
            let scalar = !matches!(
                v,
                serde_json::Value::Array(_) | serde_json::Value::Object(_)
            );
            if scalar && !TIMING_FIELDS.contains(&k.as_str()) && k != "status" && k != "message" {
                keys.insert(k);
            }
        }
    }
    let mut w = csv::Writer::from_writer(Vec::new());
    let mut header: Vec<&str> = vec!["point"];
    header.extend(sweep.axes.iter().map(|(k, _)| k.as_str()));
    header.extend(["status", "message"]);
    header.extend(keys.iter().copied());
    w.write_record(&header).expect("writing to memory");
    for (((point, _), summary), result) in jobs.iter().zip(&summaries).zip(results) {
        let mut row: Vec<String> = vec![point.name.clone()];
        row.extend(
            point
                .values
                .iter()
                .map(|(_, v)| v.trim_matches('"').to_string()),
        );
        let field = |k: &str| {
            summary
                .as_ref()
                .and_then(|m| m.get(k))
                .map_or(String::new(), scalar_text)
        };
        let (status, message) = match (&result.status, summary) {
            (Status::Failed(m), None) => ("failed".to_string(), m.clone()),
            (Status::Interrupted, None) => ("not run".to_string(), String::new()),
            _ => (field("status"), field("message")),
        };
        row.extend([status, message]);
        row.extend(keys.iter().map(|k| field(k)));
        w.write_record(&row).expect("writing to memory");
    }
    w.into_inner().expect("writing to memory")
}

/// A JSON scalar as CSV text (null: empty; numbers in their shortest
/// round-trip form).
fn scalar_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => String::new(),
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A TOML value as the text of a `--set` value.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => format!("\"{s}\""),
        other => other.to_string(),
    }
}

/// Splits case text into the base case and its `[sweep]` table, if any.
pub fn split_case(src: &str) -> Result<(String, Option<Sweep>), String> {
    let mut table: toml::Table = src
        .parse()
        .map_err(|e: toml::de::Error| format!("invalid TOML: {}", e.message()))?;
    let Some(sweep) = table.remove("sweep") else {
        return Ok((src.to_string(), None));
    };
    let Some(sweep) = sweep.as_table() else {
        return Err("`sweep` must be a table ([sweep])".into());
    };
    let sweep = Sweep::from_table(sweep)?;
    // The base keeps the file's lines (so errors name the user's line
    // numbers) where the [sweep] table can be blanked out as text.
    let base = blank_sweep_table(src)
        .filter(|b| b.parse::<toml::Table>().ok().as_ref() == Some(&table))
        .unwrap_or_else(|| toml::to_string(&table).expect("a table serialises"));
    Ok((base, Some(sweep)))
}

/// `src` with the lines of its `[sweep]` table (header to the next table
/// header) made empty, if it has one such header.
fn blank_sweep_table(src: &str) -> Option<String> {
    let lines: Vec<&str> = src.lines().collect();
    let header = |l: &str| l.trim_start().starts_with('[');
    let start = lines.iter().position(|l| {
        let t = l.trim();
        t == "[sweep]" || (t.starts_with("[sweep]") && t[7..].trim_start().starts_with('#'))
    })?;
    let end = (start + 1..lines.len())
        .find(|&k| header(lines[k]))
        .unwrap_or(lines.len());
    let kept: Vec<&str> = lines
        .iter()
        .enumerate()
        .map(|(k, l)| if (start..end).contains(&k) { "" } else { l })
        .collect();
    Some(kept.join("\n") + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn product_and_zip_expand_in_order_with_names() {
        let s = Sweep::from_args(
            &[
                "physics.slope_deg=25,28".into(),
                "bed.phi0=0.562,0.592".into(),
            ],
            false,
        )
        .unwrap();
        let names: Vec<String> = s.points().into_iter().map(|p| p.name).collect();
        assert_eq!(
            names,
            [
                "slope_deg=25@phi0=0.562",
                "slope_deg=25@phi0=0.592",
                "slope_deg=28@phi0=0.562",
                "slope_deg=28@phi0=0.592"
            ]
        );
        let z = Sweep::from_args(
            &[
                "physics.slope_deg=25,28".into(),
                "bed.phi0=0.562,0.592".into(),
            ],
            true,
        )
        .unwrap();
        let sets: Vec<Vec<String>> = z.points().iter().map(Point::sets).collect();
        assert_eq!(
            sets,
            [
                ["physics.slope_deg=25", "bed.phi0=0.562"],
                ["physics.slope_deg=28", "bed.phi0=0.592"]
            ]
        );
        let bad = Sweep::from_args(&["a.b=1,2".into(), "c.d=1".into()], true);
        assert!(bad.unwrap_err().contains("one length"));
    }

    #[test]
    fn a_sweep_table_is_read_from_the_case_file() {
        let src = "name = \"k\"\n[bed]\nphi0 = 0.58\n[sweep]\nmode = \"zip\"\n\"closures\" = [\"paper\", \"sedfoam\"]\n\"dilatancy.k1\" = [0.04, 4.0]\n";
        let (base, sweep) = split_case(src).unwrap();
        assert!(!base.contains("sweep"));
        let points = sweep.unwrap().points();
        assert_eq!(
            points[0].sets(),
            ["closures=\"paper\"", "dilatancy.k1=0.04"]
        );
        assert_eq!(points[1].name, "closures=sedfoam@k1=4.0");
        assert!(split_case("[sweep]\nmode = \"all\"\n").is_err());
        // Keys in the file's order; the base keeps the file's lines.
        let src = "[sweep]\n\"physics.slope_deg\" = [25.0, 28.0]\n\"bed.phi0\" = [0.58]\n[bed]\nphi0 = 0.58\n";
        let (base, sweep) = split_case(src).unwrap();
        assert_eq!(sweep.unwrap().points()[0].name, "slope_deg=25.0@phi0=0.58");
        assert_eq!(base.lines().nth(4), Some("phi0 = 0.58"));
        let dup = Sweep::from_args(&["physics.slope_deg=25,25".into()], false);
        assert!(dup.unwrap_err().contains("repeats"));
        assert!(split_case("[sweep]\n\"a.b\" = 3\n").is_err());
    }
}
