//! Run outputs: `case.resolved.toml`, `timeseries.csv`, `profiles.csv`,
//! `summary.json`, `checkpoint.json`, and a state dump when a run fails
//! (every file and column: docs/OUTPUTS.md).
//!
//! Every file is written to a temporary name in the same directory and
//! renamed into place, so a reader never sees a half-written file and an
//! interrupted write leaves the previous version intact. A run holds a lock
//! on its directory ([`RunDir`]) while it writes there.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::case::Case;
use crate::diagnostics::{FieldFrame, Profile, Sample, SlopeRow};
use crate::simulation::{CHECKPOINT_VERSION, Checkpoint, Outcome, Simulation, Stop};
use crate::vtk;

/// Version of the output format: the files, their columns and their
/// meaning (CHANGELOG.md lists what changed).
pub const SCHEMA_VERSION: u32 = 3;

/// The git commit of the build (`unknown` outside a git checkout).
pub const COMMIT: &str = env!("DILATANT_COMMIT");

/// Hash of the build's sources.
pub const SOURCE_HASH: &str = env!("DILATANT_SOURCE_HASH");

/// Header of `timeseries.csv`.
pub const TIMESERIES_HEADER: [&str; 19] = [
    "t",
    "t_star",
    "h_bed",
    "u_surf",
    "u_surf_star",
    "phi_mean",
    "iv_mean",
    "phi_max",
    "p_bottom",
    "p_bottom_star",
    "p_bottom_cell5",
    "h_bed_paper",
    "u_surf_paper",
    "u_surf_sedfoam",
    "grain_volume",
    "dt",
    "steps",
    "u_probe",
    "p_probe",
];

/// Header of `profiles.csv` (long format: one row per time and cell).
pub const PROFILE_HEADER: [&str; 18] = [
    "t",
    "t_star",
    "cell",
    "y",
    "phi",
    "phi_pl",
    "us_x",
    "us_y",
    "uf_x",
    "uf_y",
    "p",
    "p_particle",
    "p_contact",
    "p_shear",
    "p_particle_excess",
    "strain_rate",
    "iv",
    "delta",
];

/// Writes `contents` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, contents: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)?;
    // Make the rename durable (best effort: not every filesystem allows it).
    if let Ok(d) = File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Name of the checkpoint file in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// Name of the lock file in a run directory.
pub const LOCK_FILE: &str = ".lock";

pub use crate::fmt::{DIGITS, number};

/// An optional number: empty when `None`.
fn opt(v: Option<f64>) -> String {
    v.map(number).unwrap_or_default()
}

/// One CSV record, as the csv crate writes it.
fn record(row: &[String]) -> Vec<u8> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(row).expect("in memory");
    w.into_inner().expect("in memory")
}

fn timeseries_row(s: &Sample) -> Vec<String> {
    vec![
        number(s.t),
        number(s.t_star),
        opt(s.h_bed),
        opt(s.u_surf),
        opt(s.u_surf_star),
        opt(s.phi_mean),
        opt(s.iv_mean),
        number(s.phi_max),
        number(s.p_bottom),
        number(s.p_bottom_star),
        number(s.p_bottom_cell5),
        opt(s.h_bed_paper),
        opt(s.u_surf_paper),
        opt(s.u_surf_sedfoam),
        // All digits: it is conserved to round-off.
        format!("{:e}", s.grain_volume),
        number(s.dt),
        s.steps.to_string(),
        opt(s.u_probe),
        opt(s.p_probe),
    ]
}

fn profile_rows(p: &Profile) -> Vec<u8> {
    let mut out = Vec::new();
    for j in 0..p.y.len() {
        let row = [
            number(p.t),
            number(p.t_star),
            j.to_string(),
            number(p.y[j]),
            number(p.phi[j]),
            opt(p.phi_pl[j]),
            opt(p.us_x[j]),
            opt(p.us_y[j]),
            number(p.uf_x[j]),
            number(p.uf_y[j]),
            number(p.p[j]),
            number(p.p_particle[j]),
            number(p.p_contact[j]),
            number(p.p_shear[j]),
            number(p.p_particle_excess[j]),
            opt(p.strain_rate[j]),
            opt(p.iv[j]),
            opt(p.delta[j]),
        ];
        out.extend(record(&row));
    }
    out
}

/// Directory of the VTK field frames in a run directory.
pub const FIELDS_DIR: &str = "fields";

fn field_file(index: usize) -> String {
    format!("fields_{index:05}.vtr")
}

/// `slope.csv`: a row per time and x-column.
pub fn slope_csv(rows: &[SlopeRow]) -> Vec<u8> {
    let mut out = record(&["t", "x", "h_bed", "u_surf"].map(String::from));
    for r in rows {
        for (i, x) in r.x.iter().enumerate() {
            out.extend(record(&[
                number(r.t),
                number(*x),
                opt(r.h_bed[i]),
                opt(r.u_surf[i]),
            ]));
        }
    }
    out
}

/// `fronts.csv`: a row per time.
pub fn fronts_csv(rows: &[SlopeRow]) -> Vec<u8> {
    let mut out = record(&["t", "x_front", "grain_volume"].map(String::from));
    for r in rows {
        out.extend(record(&[
            number(r.t),
            opt(r.front),
            format!("{:e}", r.grain_volume),
        ]));
    }
    out
}

/// `timeseries.csv` of `samples`.
pub fn timeseries_csv(samples: &[Sample]) -> Vec<u8> {
    CsvCache::default().timeseries(samples).to_vec()
}

/// `profiles.csv` of `profiles`.
pub fn profiles_csv(profiles: &[Profile]) -> Vec<u8> {
    CsvCache::default().profiles(profiles).to_vec()
}

/// The text of a CSV file whose rows only grow (the time series and the
/// profiles of a run): rows are formatted once, not at every flush.
#[derive(Default)]
pub struct CsvCache {
    /// Items formatted, and the time of the last one (a check that the
    /// items are the same run's).
    items: usize,
    last_t: f64,
    bytes: Vec<u8>,
}

impl CsvCache {
    fn extend<T>(
        &mut self,
        items: &[T],
        header: &[&str],
        t: impl Fn(&T) -> f64,
        rows: impl Fn(&T) -> Vec<u8>,
    ) -> &[u8] {
        let same = self.items <= items.len()
            && (self.items == 0 || t(&items[self.items - 1]).to_bits() == self.last_t.to_bits());
        if !same || self.bytes.is_empty() {
            self.items = 0;
            let h: Vec<String> = header.iter().map(|s| s.to_string()).collect();
            self.bytes = record(&h);
        }
        for item in &items[self.items..] {
            self.bytes.extend(rows(item));
            self.last_t = t(item);
        }
        self.items = items.len();
        &self.bytes
    }

    /// The bytes of `timeseries.csv`.
    pub fn timeseries(&mut self, samples: &[Sample]) -> &[u8] {
        self.extend(
            samples,
            &TIMESERIES_HEADER,
            |s| s.t,
            |s| record(&timeseries_row(s)),
        )
    }

    /// The bytes of `profiles.csv`.
    pub fn profiles(&mut self, profiles: &[Profile]) -> &[u8] {
        self.extend(profiles, &PROFILE_HEADER, |p| p.t, profile_rows)
    }
}

/// `summary.json` (docs/OUTPUTS.md).
#[derive(Serialize, Debug, Clone)]
pub struct Summary {
    pub name: String,
    pub status: String,
    pub message: Option<String>,
    pub warnings: Vec<String>,
    pub version: String,
    pub commit: String,
    pub source_hash: String,
    pub schema_version: u32,
    pub t_final: f64,
    pub h_bed_final: Option<f64>,
    pub u_surf_final: Option<f64>,
    pub u_surf_star_final: Option<f64>,
    pub u_surf_max: Option<f64>,
    pub u_surf_star_max: Option<f64>,
    pub t_u_surf_max: Option<f64>,
    pub p_bottom_min: Option<f64>,
    pub t_p_bottom_min: Option<f64>,
    pub p_bottom_max: Option<f64>,
    pub t_p_bottom_max: Option<f64>,
    pub phi_pl0: f64,
    /// The paper's φ0 and h0 (2.19) at the tilt.
    pub phi0: Option<f64>,
    pub h0: Option<f64>,
    /// The half-maximum bed surface and the mean φ below it at the tilt.
    pub h_bed_initial: Option<f64>,
    pub phi_mean_initial: Option<f64>,
    pub grain_volume_initial: f64,
    pub grain_volume_final: f64,
    pub grain_volume_relative_change: f64,
    /// Closed form of docs/MODEL.md §8 (uniform layer, φ = φ_∞, no top wall).
    pub steady_u_surf: Option<f64>,
    pub steady_u_surf_star: Option<f64>,
    /// Steady flow in this column: with the top wall's Couette stress and
    /// the φ_pl clip (`dilatant::steady`); 1-D columns only.
    pub steady_u_surf_column: Option<f64>,
    pub steady_u_surf_star_column: Option<f64>,
    pub steps: usize,
    pub settle_steps: usize,
    pub rejected_steps: usize,
    pub newton_iterations: usize,
    /// Jacobian assemblies (one per Newton iteration plus line-search
    /// re-assemblies).
    pub jacobians: usize,
    /// Residual-only assemblies (shortened line-search trials).
    pub residuals: usize,
    /// Line-search trials assembled over a window of rows only.
    pub window_residuals: usize,
    /// Of `jacobians`, those assembled below the kept clear-fluid rows only
    /// (`solver.reuse_clear_fluid`).
    pub partial_jacobians: usize,
    /// Attempts whose kept clear-fluid rows took grains (then re-factored).
    pub unfrozen: usize,
    /// Times the Newton rescue mode raised its level.
    pub rescues: usize,
    /// Sparse path (a grid that is not the single column; 0 on the
    /// column): numeric LU factorisations, GMRES iterations, GMRES solves
    /// solved directly after missing their tolerance.
    pub factorisations: usize,
    pub krylov_iterations: usize,
    pub krylov_fallbacks: usize,
    /// Cells emptied of a drifted negative content on acceptance, the
    /// deficit taken from the cells with grains (docs/NUMERICS.md §6).
    pub refilled_cells: usize,
    /// Wall-clock seconds of the whole run, over all its legs.
    pub wall_seconds: f64,
    /// Of the wall time over all legs: residual and Jacobian assembly,
    /// linear solves (factorisations included), sparse numeric
    /// factorisations.
    pub assembly_seconds: f64,
    pub linear_seconds: f64,
    pub factorisation_seconds: f64,
    pub time_scale: f64,
    pub velocity_scale: f64,
    pub pressure_scale: f64,
}

/// The (value, time) of the extreme of `f` over the samples.
fn extreme(
    samples: &[Sample],
    f: impl Fn(&Sample) -> Option<f64>,
    max: bool,
) -> Option<(f64, f64)> {
    samples.iter().filter_map(|s| f(s).map(|v| (v, s.t))).fold(
        None,
        |acc: Option<(f64, f64)>, (v, t)| match acc {
            Some((a, _)) if (max && a >= v) || (!max && a <= v) => acc,
            _ => Some((v, t)),
        },
    )
}

impl Summary {
    pub fn new(sim: &Simulation, out: &Outcome, wall_seconds: f64) -> Summary {
        let last = out.samples.last().copied().unwrap_or_default();
        let work = out.work_seconds_before.plus(&out.stats);
        let u_max = extreme(&out.samples, |s| s.u_surf, true);
        let p_min = extreme(&out.samples, |s| Some(s.p_bottom), false);
        let p_max = extreme(&out.samples, |s| Some(s.p_bottom), true);
        let (status, message) = match &out.stopped {
            None => ("finished".to_string(), None),
            Some(Stop::Interrupted { t }) => (
                "interrupted".to_string(),
                Some(format!("interrupted at t = {t} s after the tilt")),
            ),
            Some(Stop::Failed { stage, error }) => {
                ("failed".to_string(), Some(format!("{stage:?}: {error}")))
            }
        };
        let steady = sim.steady_surface_velocity();
        let column = sim.steady_column_flow();
        let v = out.scales.velocity;
        Summary {
            name: sim.case.name.clone(),
            status,
            message,
            warnings: out.warnings.clone(),
            version: CHECKPOINT_VERSION.into(),
            commit: COMMIT.into(),
            source_hash: SOURCE_HASH.into(),
            schema_version: SCHEMA_VERSION,
            t_final: last.t,
            h_bed_final: last.h_bed,
            u_surf_final: last.u_surf,
            u_surf_star_final: last.u_surf_star,
            u_surf_max: u_max.map(|m| m.0),
            u_surf_star_max: u_max.map(|m| m.0 / v),
            t_u_surf_max: u_max.map(|m| m.1),
            p_bottom_min: p_min.map(|m| m.0),
            t_p_bottom_min: p_min.map(|m| m.1),
            p_bottom_max: p_max.map(|m| m.0),
            t_p_bottom_max: p_max.map(|m| m.1),
            phi_pl0: out.initial.phi_pl0,
            phi0: out.initial.phi0,
            h0: out.initial.h0,
            h_bed_initial: out.initial.h_bed,
            phi_mean_initial: out.initial.phi_mean,
            grain_volume_initial: out.grain_volume_initial,
            grain_volume_final: out.grain_volume_final,
            grain_volume_relative_change: (out.grain_volume_final - out.grain_volume_initial)
                / out.grain_volume_initial,
            steady_u_surf: steady.map(|s| s.u_surf),
            steady_u_surf_star: steady.map(|s| s.u_surf / v),
            steady_u_surf_column: column.map(|s| s.u_surf),
            steady_u_surf_star_column: column.map(|s| s.u_surf / v),
            steps: out.stats.steps,
            settle_steps: out.initial.settle_steps,
            rejected_steps: out.stats.rejected_error + out.stats.rejected_newton,
            newton_iterations: out.stats.newton_iterations,
            jacobians: out.stats.jacobians,
            residuals: out.stats.residuals,
            window_residuals: out.stats.window_residuals,
            partial_jacobians: out.stats.partial_jacobians,
            unfrozen: out.stats.unfrozen,
            rescues: out.stats.rescues,
            factorisations: out.stats.factorisations,
            krylov_iterations: out.stats.krylov_iterations,
            krylov_fallbacks: out.stats.krylov_fallbacks,
            refilled_cells: out.stats.refilled_cells,
            wall_seconds,
            assembly_seconds: work.assembly,
            linear_seconds: work.linear,
            factorisation_seconds: work.factorisation,
            time_scale: out.scales.time,
            velocity_scale: v,
            pressure_scale: out.scales.pressure,
        }
    }
}

/// First line of `case.resolved.toml`.
const RESOLVED_HEADER: &str = "# Resolved by dilatant: every key with the value used.\n";

/// The text of `case.resolved.toml`: the header, the fixed model
/// constants that are not case keys (as comments), and the case, with the
/// values that the rheology preset and the closure set supply written as
/// comments where they apply (keys they would be as values would override
/// the preset when the file is reused with another one).
pub fn resolved_text(case: &Case) -> String {
    let c = case.closures();
    let constants = format!(
        "# Fixed constants of the closures (not case keys, docs/MODEL.md):\n\
         #   phi_mG = {} (SedFoam's fluid viscosity and p_inf), contact-pressure gap floor = {},\n\
         #   p_inf gap floor = {}, P floor of I_v in phi_inf = {} Pa\n",
        c.phi_mg,
        c.contact.gap_floor,
        crate::closures::shear_pressure::GAP_FLOOR,
        c.dilatancy.phi_inf_p_floor,
    );
    let r = &c.rheology;
    let rheology = format!(
        "# values used: mu_s = {}, delta_mu = {}, i0 = {}, phi_c = {}",
        r.mu_s, r.delta_mu, r.i0, r.phi_c
    );
    let dilatancy = format!(
        "# value used: delta_clip = {} (the closure set's unless given)",
        c.dilatancy.delta_clip
    );
    let mut text = format!("{RESOLVED_HEADER}{constants}");
    for line in case.to_toml().lines() {
        text.push_str(line);
        text.push('\n');
        if line == "[rheology]" {
            text.push_str(&rheology);
            text.push('\n');
        } else if line == "[dilatancy]" {
            text.push_str(&dilatancy);
            text.push('\n');
        }
    }
    text
}

/// The case part of a `case.resolved.toml` text (without comment lines).
fn strip_header(text: &str) -> String {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| format!("{l}\n"))
        .collect()
}

/// The files of one run directory, held under its lock.
pub struct RunDir {
    pub dir: PathBuf,
    /// Locked while this value lives; the lock is released on drop.
    _lock: File,
    /// The time series and profiles formatted so far.
    cache: std::sync::Mutex<(CsvCache, CsvCache)>,
}

/// Why a run directory cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error(
        "{0} holds the results of a different case (its case.resolved.toml differs); \
         choose another --out directory or pass --force to overwrite"
    )]
    OtherCase(PathBuf),
    #[error("{0} is in use by another dilatant run (its lock is held); wait for it to end")]
    Locked(PathBuf),
    #[error("cannot use {0}: {1}")]
    Io(PathBuf, std::io::Error),
}

impl RunDir {
    /// Creates (or reuses) `dir` for a run of `case` and locks it,
    /// refusing one that holds another case's results unless `force`.
    pub fn create(dir: &Path, case: &Case, force: bool) -> Result<RunDir, RunDirError> {
        let io = |e| RunDirError::Io(dir.to_path_buf(), e);
        std::fs::create_dir_all(dir).map_err(io)?;
        let run = RunDir::lock(dir)?;
        let resolved = dir.join("case.resolved.toml");
        if !force
            && let Ok(old) = std::fs::read_to_string(&resolved)
            && strip_header(&old) != case.to_toml()
        {
            return Err(RunDirError::OtherCase(dir.to_path_buf()));
        }
        Ok(run)
    }

    /// Opens and locks an existing run directory (to resume a run in it).
    pub fn open(dir: &Path) -> Result<RunDir, RunDirError> {
        if !dir.is_dir() {
            return Err(RunDirError::Io(
                dir.to_path_buf(),
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such run directory"),
            ));
        }
        RunDir::lock(dir)
    }

    fn lock(dir: &Path) -> Result<RunDir, RunDirError> {
        let io = |e| RunDirError::Io(dir.to_path_buf(), e);
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(dir.join(LOCK_FILE))
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => Ok(RunDir {
                dir: dir.to_path_buf(),
                _lock: file,
                cache: Default::default(),
            }),
            Err(std::fs::TryLockError::WouldBlock) => Err(RunDirError::Locked(dir.to_path_buf())),
            Err(std::fs::TryLockError::Error(e)) => Err(io(e)),
        }
    }

    pub fn read_checkpoint(&self) -> Result<Checkpoint, String> {
        let path = self.dir.join(CHECKPOINT_FILE);
        let text = std::fs::read_to_string(&path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        serde_json::from_str(&text)
            .map_err(|e| format!("{} is not a valid checkpoint: {e}", path.display()))
    }

    /// Writes the checkpoint and flushes the outputs it holds.
    pub fn write_checkpoint(&self, cp: &Checkpoint) -> std::io::Result<()> {
        let json = serde_json::to_vec(cp).expect("plain data");
        write_atomic(&self.dir.join(CHECKPOINT_FILE), &json)?;
        let Some(run) = &cp.run else {
            return Ok(());
        };
        self.write_series(&run.samples, &run.profiles, &run.slope)
    }

    fn write_series(
        &self,
        samples: &[Sample],
        profiles: &[Profile],
        slope: &[SlopeRow],
    ) -> std::io::Result<()> {
        let mut cache = self.cache.lock().unwrap_or_else(|e| e.into_inner());
        let (ts, pr) = &mut *cache;
        write_atomic(&self.dir.join("timeseries.csv"), ts.timeseries(samples))?;
        write_atomic(&self.dir.join("profiles.csv"), pr.profiles(profiles))?;
        if slope.is_empty() {
            return Ok(());
        }
        write_atomic(&self.dir.join("slope.csv"), &slope_csv(slope))?;
        write_atomic(&self.dir.join("fronts.csv"), &fronts_csv(slope))
    }

    /// Writes field frame `index` (`fields/fields_<index>.vtr`) and the
    /// collection `fields.pvd` of every frame so far.
    pub fn write_fields(
        &self,
        index: usize,
        frame: &FieldFrame,
        times: &[f64],
    ) -> std::io::Result<()> {
        let dir = self.dir.join(FIELDS_DIR);
        std::fs::create_dir_all(&dir)?;
        write_atomic(&dir.join(field_file(index)), &vtk::rectilinear(frame))?;
        let entries: Vec<(f64, String)> = times
            .iter()
            .enumerate()
            .map(|(k, &t)| (t, format!("{FIELDS_DIR}/{}", field_file(k))))
            .collect();
        write_atomic(&self.dir.join("fields.pvd"), &vtk::collection(&entries))
    }

    pub fn write_case(&self, case: &Case) -> std::io::Result<()> {
        write_atomic(
            &self.dir.join("case.resolved.toml"),
            resolved_text(case).as_bytes(),
        )
    }

    /// Writes the time series, profiles and summary; on failure also the
    /// last good state as `failure_state.csv` (the diagnosed column) and,
    /// for a box, `failure_state.vtr` (the whole grid).
    pub fn write_outcome(
        &self,
        sim: &Simulation,
        out: &Outcome,
        wall_seconds: f64,
    ) -> std::io::Result<Summary> {
        self.write_series(&out.samples, &out.profiles, &out.slope)?;
        if matches!(out.stopped, Some(Stop::Failed { .. })) {
            write_atomic(
                &self.dir.join("failure_state.csv"),
                &profiles_csv(std::slice::from_ref(&out.final_profile)),
            )?;
            if let Some(frame) = &out.failure_fields {
                write_atomic(
                    &self.dir.join("failure_state.vtr"),
                    &vtk::rectilinear(frame),
                )?;
            }
        }
        let summary = Summary::new(sim, out, wall_seconds);
        let json = serde_json::to_string_pretty(&summary).expect("plain data") + "\n";
        write_atomic(&self.dir.join("summary.json"), json.as_bytes())?;
        Ok(summary)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_resolved_header_is_stripped() {
        let c = Case::default();
        assert_eq!(strip_header(&resolved_text(&c)), c.to_toml());
    }
}
