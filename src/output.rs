//! Run outputs: `case.resolved.toml`, `timeseries.csv`, `profiles.csv`,
//! `summary.json`, and a state dump when a run fails.
//!
//! Every file is written to a temporary name in the same directory and
//! renamed into place, so a reader never sees a half-written file and an
//! interrupted write leaves the previous version intact.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::simulation::{Checkpoint, Outcome, Profile, Sample, Simulation, Stop};

/// Header of `timeseries.csv`.
pub const TIMESERIES_HEADER: [&str; 14] = [
    "t",
    "t_star",
    "u_surf",
    "u_surf_star",
    "u_surf_sedfoam",
    "p_bottom",
    "p_bottom_star",
    "p_bottom_cell5",
    "h_bed",
    "phi_mean",
    "iv_mean",
    "grain_volume",
    "dt",
    "steps",
];

/// Header of `profiles.csv` (long format: one row per time and cell).
pub const PROFILE_HEADER: [&str; 17] = [
    "t",
    "t_star",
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
    "iv",
    "delta",
    "cell",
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
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(contents)?;
        f.sync_all()
    })();
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path)?;
    // Make the rename durable (best effort: not every filesystem allows it).
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
    Ok(())
}

/// Name of the checkpoint file in a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

fn fmt(v: f64) -> String {
    // Shortest representation that round-trips: bit-exact, deterministic.
    format!("{v:e}")
}

pub fn timeseries_csv(samples: &[Sample]) -> Vec<u8> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(TIMESERIES_HEADER).expect("in memory");
    for s in samples {
        let row = [
            fmt(s.t),
            fmt(s.t_star),
            fmt(s.u_surf),
            fmt(s.u_surf_star),
            fmt(s.u_surf_sedfoam),
            fmt(s.p_bottom),
            fmt(s.p_bottom_star),
            fmt(s.p_bottom_cell5),
            fmt(s.h_bed),
            fmt(s.phi_mean),
            fmt(s.iv_mean),
            fmt(s.grain_volume),
            fmt(s.dt),
            s.steps.to_string(),
        ];
        w.write_record(&row).expect("in memory");
    }
    w.into_inner().expect("in memory")
}

pub fn profiles_csv(profiles: &[Profile]) -> Vec<u8> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(PROFILE_HEADER).expect("in memory");
    for p in profiles {
        for j in 0..p.y.len() {
            let row = [
                fmt(p.t),
                fmt(p.t_star),
                fmt(p.y[j]),
                fmt(p.phi[j]),
                fmt(p.phi_pl[j]),
                fmt(p.us_x[j]),
                fmt(p.us_y[j]),
                fmt(p.uf_x[j]),
                fmt(p.uf_y[j]),
                fmt(p.p[j]),
                fmt(p.p_particle[j]),
                fmt(p.p_contact[j]),
                fmt(p.p_shear[j]),
                fmt(p.p_particle_excess[j]),
                fmt(p.iv[j]),
                fmt(p.delta[j]),
                j.to_string(),
            ];
            w.write_record(&row).expect("in memory");
        }
    }
    w.into_inner().expect("in memory")
}

/// `summary.json`.
#[derive(Serialize, Debug, Clone)]
pub struct Summary {
    pub name: String,
    pub status: String,
    pub message: Option<String>,
    pub t_final: f64,
    pub u_surf_final: f64,
    pub u_surf_star_final: f64,
    pub u_surf_max: f64,
    pub u_surf_star_max: f64,
    pub t_u_surf_max: f64,
    pub p_bottom_min: f64,
    pub t_p_bottom_min: f64,
    pub p_bottom_max: f64,
    pub t_p_bottom_max: f64,
    pub phi0: f64,
    pub h0: f64,
    pub phi_pl0: f64,
    pub grain_volume_initial: f64,
    pub grain_volume_final: f64,
    pub grain_volume_relative_change: f64,
    /// Closed form of MODEL.md §9 (uniform layer, φ = φ_∞, no top wall).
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
    pub wall_seconds: f64,
    pub time_scale: f64,
    pub velocity_scale: f64,
}

impl Summary {
    pub fn new(sim: &Simulation, out: &Outcome, wall_seconds: f64) -> Summary {
        let last = out.samples.last().copied().unwrap_or_default();
        let ext = |f: &dyn Fn(&Sample) -> f64, max: bool| {
            out.samples
                .iter()
                .map(|s| (f(s), s.t))
                .fold(None, |acc: Option<(f64, f64)>, (v, t)| match acc {
                    Some((a, _)) if (max && a >= v) || (!max && a <= v) => acc,
                    _ => Some((v, t)),
                })
                .unwrap_or((f64::NAN, f64::NAN))
        };
        let (u_max, t_u_max) = ext(&|s| s.u_surf, true);
        let (p_min, t_p_min) = ext(&|s| s.p_bottom, false);
        let (p_max, t_p_max) = ext(&|s| s.p_bottom, true);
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
        let v = sim.scales.velocity;
        Summary {
            name: sim.case.name.clone(),
            status,
            message,
            t_final: last.t,
            u_surf_final: last.u_surf,
            u_surf_star_final: last.u_surf_star,
            u_surf_max: u_max,
            u_surf_star_max: u_max / v,
            t_u_surf_max: t_u_max,
            p_bottom_min: p_min,
            t_p_bottom_min: t_p_min,
            p_bottom_max: p_max,
            t_p_bottom_max: t_p_max,
            phi0: out.initial.phi0,
            h0: out.initial.h0,
            phi_pl0: out.initial.phi_pl0,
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
            wall_seconds,
            time_scale: sim.scales.time,
            velocity_scale: v,
        }
    }
}

/// First line of `case.resolved.toml`.
const RESOLVED_HEADER: &str = "# Resolved by dilatant: every key with its value.\n";

fn strip_header(text: &str) -> &str {
    text.strip_prefix(RESOLVED_HEADER).unwrap_or(text)
}

/// The files of one run directory.
pub struct RunDir {
    pub dir: PathBuf,
}

/// Why a run directory cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RunDirError {
    #[error(
        "{0} holds the results of a different case (its case.resolved.toml differs); \
         choose another --out directory or pass --force to overwrite"
    )]
    OtherCase(PathBuf),
    #[error("cannot use {0}: {1}")]
    Io(PathBuf, std::io::Error),
}

impl RunDir {
    /// Creates `dir`, refusing one that holds another case's results
    /// unless `force`.
    pub fn create(dir: &Path, sim: &Simulation, force: bool) -> Result<RunDir, RunDirError> {
        let io = |e| RunDirError::Io(dir.to_path_buf(), e);
        std::fs::create_dir_all(dir).map_err(io)?;
        let resolved = dir.join("case.resolved.toml");
        if !force
            && let Ok(old) = std::fs::read_to_string(&resolved)
            && strip_header(&old) != sim.case.to_toml()
        {
            return Err(RunDirError::OtherCase(dir.to_path_buf()));
        }
        Ok(RunDir {
            dir: dir.to_path_buf(),
        })
    }

    /// Opens an existing run directory to resume from.
    pub fn open(dir: &Path) -> RunDir {
        RunDir {
            dir: dir.to_path_buf(),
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
        write_atomic(
            &self.dir.join("timeseries.csv"),
            &timeseries_csv(&run.samples),
        )?;
        write_atomic(&self.dir.join("profiles.csv"), &profiles_csv(&run.profiles))
    }

    pub fn write_case(&self, sim: &Simulation) -> std::io::Result<()> {
        let text = format!("{RESOLVED_HEADER}{}", sim.case.to_toml());
        write_atomic(&self.dir.join("case.resolved.toml"), text.as_bytes())
    }

    /// Writes the time series, profiles and summary; on failure also the
    /// last state as `failure_state.csv`.
    pub fn write_outcome(
        &self,
        sim: &Simulation,
        out: &Outcome,
        wall_seconds: f64,
    ) -> std::io::Result<Summary> {
        write_atomic(
            &self.dir.join("timeseries.csv"),
            &timeseries_csv(&out.samples),
        )?;
        write_atomic(&self.dir.join("profiles.csv"), &profiles_csv(&out.profiles))?;
        if matches!(out.stopped, Some(Stop::Failed { .. })) {
            write_atomic(
                &self.dir.join("failure_state.csv"),
                &profiles_csv(std::slice::from_ref(&out.final_profile)),
            )?;
        }
        let summary = Summary::new(sim, out, wall_seconds);
        let json = serde_json::to_string_pretty(&summary).expect("plain data") + "\n";
        write_atomic(&self.dir.join("summary.json"), json.as_bytes())?;
        Ok(summary)
    }
}
