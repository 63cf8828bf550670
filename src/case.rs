//! Case files: a TOML description of one run, its defaults, `--set`
//! overrides and validation.
//!
//! Loading is three steps, each with its own error class:
//! 1. TOML syntax (`toml` reports line and column);
//! 2. structure: unknown keys (with a "did you mean"), wrong types — the
//!    dotted key path comes from `serde_path_to_error`, the line from a scan
//!    of the source;
//! 3. ranges and cross-key consistency ([`Case::validate`]), each error
//!    naming the key, the value and the valid range.
//!
//! Every key has a default (the paper's parameters), so an empty file is the
//! paper's reference run; `case.resolved.toml` writes all of them out.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

use crate::closures::{Closures, ContactPressure, Dilatancy, Form, Material, Rheology, StrainRate};
use crate::fmt::number;
use crate::mesh::{Axis, Grid};
use crate::numerics::{Check, Numerics, integer, real};

/// A case error: what is wrong, with which key, where.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseError {
    /// Source of the case (file name, or `--set`).
    pub origin: String,
    /// Line in the file (1-based), when known.
    pub line: Option<usize>,
    /// Dotted key, when the error belongs to one.
    pub key: Option<String>,
    pub message: String,
}

impl fmt::Display for CaseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.origin)?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        write!(f, ": ")?;
        if let Some(key) = &self.key {
            write!(f, "`{key}`: ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for CaseError {}

/// Every error found in a case, in file order where known.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseErrors(pub Vec<CaseError>);

impl fmt::Display for CaseErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (n, e) in self.0.iter().enumerate() {
            if n > 0 {
                write!(f, "\nerror: ")?;
            }
            write!(f, "{e}")?;
        }
        Ok(())
    }
}

impl std::error::Error for CaseErrors {}

impl From<CaseError> for CaseErrors {
    fn from(e: CaseError) -> Self {
        CaseErrors(vec![e])
    }
}

/// Which published closure set to use (docs/MODEL.md §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ClosureSet {
    /// SedFoam's implementation, which produced the paper's figures.
    #[default]
    Sedfoam,
    /// The equations as printed.
    Paper,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum StrainRateCase {
    #[default]
    Full,
    Deviatoric,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum RheologyPreset {
    #[default]
    Montella2021,
    Chevremont2019,
}

/// How the bed at the tilt is made (docs/MODEL.md §6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum BedInit {
    /// Direct static equilibrium at θ = 0 (default).
    #[default]
    Static,
    /// The paper's procedure: a suspension settles at θ = 0 with φ_pl frozen.
    Settle,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Physics {
    /// Slope angle after the tilt \[degrees\].
    pub slope_deg: f64,
    /// |g| [m s^-2].
    pub gravity: f64,
    pub rho_s: f64,
    pub rho_f: f64,
    /// Fluid kinematic viscosity [m^2 s^-1].
    pub nu_f: f64,
    /// Grain diameter \[m\].
    pub d: f64,
    /// f_k: the drag coefficient is divided by it.
    pub permeability_factor: f64,
    /// Cap on the frictional viscosity [m^2 s^-1].
    pub nu_max: f64,
    /// Regularisation rate λr [s^-1].
    pub lambda_r: f64,
    /// Floor on the particle pressure \[Pa\].
    pub p_min: f64,
    pub strain_rate: StrainRateCase,
}

impl Default for Physics {
    fn default() -> Self {
        let c = Closures::montella2021();
        Physics {
            slope_deg: 25.0,
            gravity: 9.81,
            rho_s: c.material.rho_s,
            rho_f: c.material.rho_f,
            nu_f: c.material.nu_f,
            d: c.material.d,
            permeability_factor: c.permeability_factor,
            nu_max: c.nu_max,
            lambda_r: c.lambda_r,
            p_min: c.p_min,
            strain_rate: StrainRateCase::Full,
        }
    }
}

/// μ(I_v) and φ_∞(I_v): a preset, optionally with explicit values that
/// replace the preset's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RheologyCase {
    pub preset: RheologyPreset,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mu_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delta_mu: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub i0: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phi_c: Option<f64>,
}

impl RheologyCase {
    pub fn resolve(&self) -> Rheology {
        let base = match self.preset {
            RheologyPreset::Montella2021 => Rheology::MONTELLA2021,
            RheologyPreset::Chevremont2019 => Rheology::CHEVREMONT2019,
        };
        Rheology {
            mu_s: self.mu_s.unwrap_or(base.mu_s),
            delta_mu: self.delta_mu.unwrap_or(base.delta_mu),
            i0: self.i0.unwrap_or(base.i0),
            phi_c: self.phi_c.unwrap_or(base.phi_c),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DilatancyCase {
    /// Dilatancy on after the tilt (off: the source of φ_pl is off, φ_pl
    /// frozen; p_ss still relaxes).
    pub enabled: bool,
    pub k1: f64,
    pub k2: f64,
    /// |δ| clip; default by closure set (0.5 SedFoam, 0.9 paper).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub delta_clip: Option<f64>,
    pub phi_pl_min: f64,
    pub phi_pl_max: f64,
}

impl Default for DilatancyCase {
    fn default() -> Self {
        let d = Closures::montella2021().dilatancy;
        DilatancyCase {
            enabled: true,
            k1: d.k1,
            k2: d.k2,
            delta_clip: None,
            phi_pl_min: d.phi_pl_min,
            phi_pl_max: d.phi_pl_max,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactCase {
    /// E of eq. (2.18) \[Pa\].
    pub e_modulus: f64,
    pub phi_rcp: f64,
}

impl Default for ContactCase {
    fn default() -> Self {
        let c = Closures::montella2021().contact;
        ContactCase {
            e_modulus: c.e_modulus,
            phi_rcp: c.phi_rcp,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bed {
    /// Target depth-averaged packing at the tilt (alternative to `phi_pl0`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phi0: Option<f64>,
    /// Initial plastic fraction (alternative to `phi0`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub phi_pl0: Option<f64>,
    /// Grain volume per bed area M \[m\].
    pub grain_volume: f64,
    pub init: BedInit,
    /// Length of the settling stage when `init = "settle"` \[s\].
    pub settle_time: f64,
    /// φ_top of the bed-height definition.
    pub phi_top: f64,
    /// Relative tolerance of the settling stage. Only its end state is used
    /// (the bed at rest, an equilibrium independent of the path to it):
    /// 1e-3 costs half the steps of 1e-4 and gives the same bed
    /// (docs/NUMERICS.md §7).
    pub settle_tolerance: f64,
}

impl Default for Bed {
    fn default() -> Self {
        Bed {
            phi0: None,
            phi_pl0: None,
            grain_volume: 3.05e-3,
            init: BedInit::Static,
            settle_time: 200.0,
            phi_top: 0.55,
            settle_tolerance: 1e-3,
        }
    }
}

/// The ends of the grid in x (`mesh.x_boundary`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum XBoundary {
    /// Periodic in x: the infinite slope (the 1-D column is one such cell).
    #[default]
    Periodic,
    /// No-slip walls at both ends: a closed box (paper §3.5).
    Walls,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MeshCase {
    /// Cells across the column (bed-normal, y).
    pub cells_y: usize,
    /// Column height h1 \[m\].
    pub height: f64,
    /// Ratio of the top cell height to the bottom one (1 = uniform).
    pub grading: f64,
    /// Cells along the slope (x); 1 with periodic ends is the 1-D column.
    pub cells_x: usize,
    /// Length of the grid along the slope \[m\].
    pub length: f64,
    /// The ends in x: `"periodic"` or `"walls"`.
    pub x_boundary: XBoundary,
    /// Ratio of the middle x-cell to the end ones (fine near both ends).
    pub grading_x: f64,
    /// Height of a layer of equal cells on the floor \[m\] (0: none, the y
    /// axis graded by `grading`); the cells above it grow geometrically.
    pub fine_height: f64,
    /// Cells in that layer.
    pub fine_cells: usize,
}

impl Default for MeshCase {
    fn default() -> Self {
        MeshCase {
            cells_y: 250,
            height: 0.03,
            grading: 1.0,
            cells_x: 1,
            length: COLUMN_WIDTH,
            x_boundary: XBoundary::Periodic,
            grading_x: 1.0,
            fine_height: 0.0,
            fine_cells: 0,
        }
    }
}

impl MeshCase {
    /// Whether the grid is the 1-D column (one periodic x-cell).
    pub fn is_column(&self) -> bool {
        self.cells_x == 1 && self.x_boundary == XBoundary::Periodic
    }

    /// The y axis: graded by `grading`, or the fine layer of `fine_cells`
    /// over `fine_height` with cells growing above it ([`Axis::fine_layer`];
    /// `None` when those cannot grow: a case that fails validation).
    pub fn y_axis(&self) -> Option<Axis> {
        if self.fine_height > 0.0 {
            Axis::fine_layer(self.cells_y, self.height, self.fine_cells, self.fine_height)
        } else {
            Some(Axis::graded(self.cells_y, self.height, self.grading, false))
        }
    }

    /// The growth per cell above the fine layer, if there is one.
    pub fn fine_layer_stretch(&self) -> Option<f64> {
        (self.fine_height > 0.0).then(|| {
            Axis::stretch(
                self.cells_y - self.fine_cells,
                self.height - self.fine_height,
                self.fine_height / self.fine_cells as f64,
            )
            .unwrap_or(f64::INFINITY)
        })
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TimeCase {
    /// Simulated time after the tilt \[s\].
    pub end: f64,
    /// Times after the tilt at which profiles are written \[s\] (and at the end).
    pub profiles: Vec<f64>,
    /// Smallest interval between two time-series rows \[s\].
    pub sample_interval: f64,
    /// Simulated time between checkpoints (and output flushes) \[s\].
    pub checkpoint_interval: f64,
    /// Interval of the along-slope series and the VTK fields of a grid
    /// other than the column \[s\] (the column writes neither).
    pub field_interval: f64,
}

impl Default for TimeCase {
    fn default() -> Self {
        TimeCase {
            end: 600.0,
            profiles: vec![],
            sample_interval: 0.05,
            checkpoint_interval: 60.0,
            field_interval: 10.0,
        }
    }
}

/// One run, as read from a case file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Case {
    /// Run name; the default output directory is `runs/<name>/`.
    pub name: String,
    pub description: String,
    pub closures: ClosureSet,
    pub physics: Physics,
    pub rheology: RheologyCase,
    pub dilatancy: DilatancyCase,
    pub contact: ContactCase,
    pub bed: Bed,
    pub mesh: MeshCase,
    pub time: TimeCase,
    /// Numerical settings (docs/NUMERICS.md).
    pub solver: Numerics,
}

impl Default for Case {
    fn default() -> Self {
        Case {
            name: "case".into(),
            description: String::new(),
            closures: ClosureSet::Sedfoam,
            physics: Physics::default(),
            rheology: RheologyCase::default(),
            dilatancy: DilatancyCase::default(),
            contact: ContactCase::default(),
            bed: Bed::default(),
            mesh: MeshCase::default(),
            time: TimeCase::default(),
            solver: Numerics::default(),
        }
    }
}

/// Bed packing when a case gives neither `bed.phi0` nor `bed.phi_pl0`: the
/// densest figure-2 run.
pub const DEFAULT_PHI0: f64 = 0.592;

/// Width of the periodic column \[m\] (any value: nothing varies along x).
pub const COLUMN_WIDTH: f64 = 3e-4;

/// Largest grid accepted (cells): ~8 unknowns a cell and a sparse LU of
/// the box must fit in memory.
pub const MAX_CELLS: usize = 2_000_000;

/// Smallest number of cells across the initial bed.
pub const MIN_BED_CELLS: f64 = 10.0;

impl Case {
    /// Reads, overrides and validates a case file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Case, CaseErrors> {
        let origin = path.display().to_string();
        let src = std::fs::read_to_string(path).map_err(|e| CaseError {
            origin: origin.clone(),
            line: None,
            key: None,
            message: format!("cannot read the case file: {e}"),
        })?;
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "case".into());
        Case::parse(&src, &origin, &stem, overrides)
    }

    /// Parses case text; `default_name` is used when the file has no `name`.
    ///
    /// Reports every unknown key, the first wrong type, and every range
    /// error together.
    pub fn parse(
        src: &str,
        origin: &str,
        default_name: &str,
        overrides: &[String],
    ) -> Result<Case, CaseErrors> {
        let mut table: toml::Table = src.parse().map_err(|e: toml::de::Error| {
            let line = e.span().map(|s| line_of_offset(src, s.start));
            CaseError {
                origin: origin.into(),
                line,
                key: None,
                message: format!("invalid TOML: {}", e.message()),
            }
        })?;
        let base_name = match table.get("name") {
            Some(toml::Value::String(n)) => n.clone(),
            _ => sanitise_name(default_name),
        };
        // (dotted key, the `--set` item) of every override.
        let mut overridden: Vec<(String, String)> = Vec::new();
        for item in overrides {
            let key = apply_override(&mut table, item)?;
            overridden.push((key, item.trim().to_string()));
        }
        if !table.contains_key("name") {
            table.insert("name".into(), toml::Value::String(base_name.clone()));
        }
        let keys: Vec<String> = overridden.iter().map(|(k, _)| k.clone()).collect();
        let locate = |key: String, message: String, depends: &[String]| {
            let from_set = touches(&keys, &key);
            // Overrides of the other keys the check read.
            let causes: Vec<&str> = overridden
                .iter()
                .filter(|(k, _)| !touches(std::slice::from_ref(k), &key))
                .filter(|(k, _)| depends.iter().any(|d| touches(std::slice::from_ref(k), d)))
                .map(|(_, item)| item.as_str())
                .collect();
            let message = if causes.is_empty() {
                message
            } else {
                format!("{message} (with --set {})", causes.join(", --set "))
            };
            CaseError {
                origin: if from_set {
                    "--set".into()
                } else {
                    origin.into()
                },
                line: if from_set {
                    None
                } else {
                    line_of_key(src, &key)
                },
                key: Some(key),
                message,
            }
        };
        let mut errors: Vec<CaseError> = Vec::new();
        let mut unknown = Vec::new();
        remove_unknown_keys(&mut table, &schema(), "", &mut unknown);
        errors.extend(unknown.into_iter().map(|(k, m)| locate(k, m, &[])));
        // Serde stops at the first wrong type: remove that key and retry,
        // so that every wrong type is reported.
        let mut typed = None;
        for _ in 0..MAX_TYPE_ERRORS {
            match serde_path_to_error::deserialize::<_, Case>(toml::Value::Table(table.clone())) {
                Ok(c) => {
                    typed = Some(c);
                    break;
                }
                Err(e) => {
                    let key = e.path().to_string();
                    let removed = remove_key(&mut table, &key);
                    errors.push(locate(key, explain_serde(e.into_inner().message()), &[]));
                    if !removed {
                        break;
                    }
                }
            }
        }
        let Some(mut case) = typed else {
            return Err(sorted(errors));
        };
        if case.bed.phi0.is_none() && case.bed.phi_pl0.is_none() {
            case.bed.phi0 = Some(DEFAULT_PHI0);
        }
        // A variant's description names its overrides instead of the base
        // case's text, which may state the values they replace.
        if !overridden.is_empty() && !touches(&keys, "description") {
            let items: Vec<&str> = overridden.iter().map(|(_, i)| i.as_str()).collect();
            case.description = format!("variant of {base_name}: {}", items.join(", "));
        }
        // Keys removed for a wrong type took their defaults: skip range
        // checks of those defaults, and of checks that read them.
        let bad: Vec<String> = errors.iter().filter_map(|e| e.key.clone()).collect();
        errors.extend(
            case.problems()
                .into_iter()
                .filter(|p| !bad.contains(&p.key) && !p.depends.iter().any(|d| bad.contains(d)))
                .map(|p| locate(p.key, p.message, &p.depends)),
        );
        if errors.is_empty() {
            Ok(case)
        } else {
            Err(sorted(errors))
        }
    }

    /// The case with every default written out, as TOML; parsed back, it
    /// gives the same case. (`case.resolved.toml` adds the values a preset
    /// or the closure set supplies as comments: [`crate::output::resolved_text`].)
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a case always serialises")
    }

    /// The grid of the case: the 1-D column, or a box of `mesh.cells_x`
    /// columns over `mesh.length`.
    pub fn grid(&self) -> Grid {
        let m = &self.mesh;
        let y = m.y_axis().expect("a validated case has a y axis");
        if m.is_column() {
            return Grid::column_on(y, m.length);
        }
        let x = crate::mesh::Axis::graded_both_ends(
            m.cells_x,
            m.length,
            m.grading_x,
            m.x_boundary == XBoundary::Periodic,
        );
        Grid::plane(x, y)
    }

    /// The closure model of this case.
    pub fn closures(&self) -> Closures {
        let base = Closures::montella2021();
        let form = match self.closures {
            ClosureSet::Sedfoam => Form::Sedfoam,
            ClosureSet::Paper => Form::Paper,
        };
        let p = &self.physics;
        let delta_clip = self.dilatancy.delta_clip.unwrap_or(match form {
            Form::Sedfoam => 0.5,
            Form::Paper => 0.9,
        });
        Closures {
            material: Material {
                rho_s: p.rho_s,
                rho_f: p.rho_f,
                nu_f: p.nu_f,
                d: p.d,
            },
            rheology: self.rheology.resolve(),
            contact: ContactPressure {
                e_modulus: self.contact.e_modulus,
                phi_rcp: self.contact.phi_rcp,
                gap_floor: base.contact.gap_floor,
            },
            dilatancy: Dilatancy {
                k1: self.dilatancy.k1,
                k2: self.dilatancy.k2,
                delta_clip,
                phi_pl_min: self.dilatancy.phi_pl_min,
                phi_pl_max: self.dilatancy.phi_pl_max,
                phi_inf_p_floor: base.dilatancy.phi_inf_p_floor,
            },
            drag: form,
            fluid_stress: form,
            shear_pressure: form,
            strain_rate: match p.strain_rate {
                StrainRateCase::Full => StrainRate::Full,
                StrainRateCase::Deviatoric => StrainRate::Deviatoric,
            },
            permeability_factor: p.permeability_factor,
            nu_max: p.nu_max,
            lambda_r: p.lambda_r,
            p_min: p.p_min,
            phi_mg: base.phi_mg,
        }
    }

    /// Range and consistency checks: every problem found, as (dotted key,
    /// message). A check that depends on other keys runs only when those
    /// keys are valid themselves, so one bad value gives one error.
    pub fn validate(&self) -> Vec<(String, String)> {
        self.problems()
            .into_iter()
            .map(|p| (p.key, p.message))
            .collect()
    }

    /// [`Case::validate`] with the keys each check also depends on.
    fn problems(&self) -> Vec<Problem> {
        let mut out: Vec<Problem> = Vec::new();
        let mut check = |r: Check, depends: &[&str]| {
            if let Err((key, message)) = r {
                out.push(Problem {
                    key,
                    message,
                    depends: depends.iter().map(|s| s.to_string()).collect(),
                });
            }
        };
        // Keys already reported: checks that depend on them are skipped.
        let p = &self.physics;
        check(real("physics.gravity", p.gravity, 1.0, 30.0), &[]);
        check(
            real("physics.slope_deg", p.slope_deg, 0.0, MAX_SLOPE_DEG),
            &[],
        );
        check(real("physics.rho_f", p.rho_f, 500.0, 3000.0), &[]);
        let rho_f_ok = real("", p.rho_f, 500.0, 3000.0).is_ok();
        check(real("physics.rho_s", p.rho_s, 500.0, 2e4), &[]);
        if rho_f_ok && real("", p.rho_s, 500.0, 2e4).is_ok() && p.rho_s <= 1.05 * p.rho_f {
            check(
                Err((
                    "physics.rho_s".into(),
                    format!(
                        "{} must exceed 1.05 × physics.rho_f = {} (grains must sink)",
                        p.rho_s,
                        1.05 * p.rho_f
                    ),
                )),
                &["physics.rho_f"],
            );
        }
        check(real("physics.nu_f", p.nu_f, 1e-6, 1e-3), &[]);
        check(real("physics.d", p.d, 2e-5, 2e-3), &[]);
        check(
            real(
                "physics.permeability_factor",
                p.permeability_factor,
                0.1,
                10.0,
            ),
            &[],
        );
        // Above 10 m²/s the capped frictional viscosity makes the first steps
        // after the tilt fail in some cases (docs/NUMERICS.md §9).
        check(real("physics.nu_max", p.nu_max, 0.01, 10.0), &[]);
        check(real("physics.lambda_r", p.lambda_r, 1e-9, 1e-3), &[]);
        check(real("physics.p_min", p.p_min, 1e-9, 1e-3), &[]);
        let c = &self.contact;
        check(real("contact.phi_rcp", c.phi_rcp, 0.5, 0.74), &[]);
        let rcp_ok = real("", c.phi_rcp, 0.5, 0.74).is_ok();
        // Later checks bounded by φ_rcp use the default if it is invalid
        // (its own error is reported).
        let rcp = if rcp_ok {
            c.phi_rcp
        } else {
            ContactCase::default().phi_rcp
        };
        check(real("contact.e_modulus", c.e_modulus, 0.01, 10.0), &[]);
        let r = self.rheology.resolve();
        check(real("rheology.mu_s", r.mu_s, 0.1, 1.0), &[]);
        check(real("rheology.delta_mu", r.delta_mu, 0.0, 1.0), &[]);
        check(real("rheology.i0", r.i0, 1e-4, 1.0), &[]);
        check(
            open_range("rheology.phi_c", r.phi_c, 0.5, rcp),
            &["contact.phi_rcp"],
        );
        let dl = &self.dilatancy;
        check(real("dilatancy.k1", dl.k1, 0.0, 10.0), &[]);
        check(real("dilatancy.k2", dl.k2, 0.0, 100.0), &[]);
        // The printed p_∞ (2.15) is steep below φc: with it, a dense bed's
        // shear-induced pressure runs away when it relaxes faster than this
        // (docs/NUMERICS.md §6 item 7).
        if self.closures == ClosureSet::Paper && dl.k2.is_finite() && dl.k2 > PAPER_K2_MAX {
            check(
                Err((
                    "dilatancy.k2".into(),
                    format!(
                        "{} is out of range with closures = \"paper\": valid numbers in [0, \
                         {PAPER_K2_MAX}] (with the printed p_∞ (2.15) a dense bed's \
                         shear-induced pressure runs away when it relaxes faster; \
                         measured: K2 = 30 fails within a minute); use a smaller K2 or \
                         closures = \"sedfoam\", valid up to 100",
                        number(dl.k2)
                    ),
                )),
                &["closures"],
            );
        }
        if let Some(clip) = dl.delta_clip {
            check(real("dilatancy.delta_clip", clip, 0.01, 1.0), &[]);
        }
        check(
            open_range("dilatancy.phi_pl_min", dl.phi_pl_min, 0.3, rcp),
            &["contact.phi_rcp"],
        );
        let pl_min_ok = open_range("", dl.phi_pl_min, 0.3, rcp).is_ok();
        if pl_min_ok {
            check(
                open_range("dilatancy.phi_pl_max", dl.phi_pl_max, dl.phi_pl_min, rcp),
                &["dilatancy.phi_pl_min", "contact.phi_rcp"],
            );
        }
        let pl_ok = pl_min_ok && open_range("", dl.phi_pl_max, dl.phi_pl_min, rcp).is_ok();
        let b = &self.bed;
        check(
            open_range("bed.phi_top", b.phi_top, 0.0, rcp),
            &["contact.phi_rcp"],
        );
        let top_ok = open_range("", b.phi_top, 0.0, rcp).is_ok();
        match (b.phi0, b.phi_pl0) {
            (Some(_), Some(_)) => check(
                Err((
                    "bed.phi0".into(),
                    "give either bed.phi0 or bed.phi_pl0, not both".into(),
                )),
                &["bed.phi_pl0"],
            ),
            (None, None) => check(
                Err((
                    "bed.phi0".into(),
                    "missing: give bed.phi0 (target packing) or bed.phi_pl0".into(),
                )),
                &[],
            ),
            (Some(phi0), None) if top_ok => check(
                open_range("bed.phi0", phi0, b.phi_top, rcp),
                &["bed.phi_top", "contact.phi_rcp"],
            ),
            (None, Some(phi_pl0)) if pl_ok => check(
                real("bed.phi_pl0", phi_pl0, dl.phi_pl_min, dl.phi_pl_max),
                &["dilatancy.phi_pl_min", "dilatancy.phi_pl_max"],
            ),
            _ => {}
        }
        check(real("bed.settle_time", b.settle_time, 1e-3, 1e5), &[]);
        check(
            real("bed.settle_tolerance", b.settle_tolerance, 1e-10, 0.01),
            &[],
        );
        let m = &self.mesh;
        check(real("mesh.height", m.height, 1e-4, 10.0), &[]);
        check(open_range("mesh.grading", m.grading, 0.01, 100.0), &[]);
        check(integer("mesh.cells_y", m.cells_y, 1, 100_000), &[]);
        check(integer("mesh.cells_x", m.cells_x, 1, 100_000), &[]);
        check(real("mesh.length", m.length, 1e-5, 100.0), &[]);
        check(open_range("mesh.grading_x", m.grading_x, 0.01, 100.0), &[]);
        if m.x_boundary == XBoundary::Walls && m.cells_x < 2 {
            check(
                Err((
                    "mesh.cells_x".into(),
                    format!(
                        "{} is too few for mesh.x_boundary = \"walls\": a closed box needs at \
                         least 2 cells along the slope",
                        m.cells_x
                    ),
                )),
                &["mesh.x_boundary"],
            );
        }
        if m.cells_x.saturating_mul(m.cells_y) > MAX_CELLS {
            check(
                Err((
                    "mesh.cells_x".into(),
                    format!(
                        "{} × mesh.cells_y = {} is {} cells, more than {MAX_CELLS}",
                        m.cells_x,
                        m.cells_y,
                        m.cells_x.saturating_mul(m.cells_y)
                    ),
                )),
                &["mesh.cells_y"],
            );
        }
        let mut geometry_ok = integer("", m.cells_y, 1, 100_000).is_ok()
            && real("", m.height, 1e-4, 10.0).is_ok()
            && open_range("", m.grading, 0.01, 100.0).is_ok();
        if m.fine_height != 0.0 || m.fine_cells != 0 {
            let fine_ok = geometry_ok && {
                let height = real("mesh.fine_height", m.fine_height, 1e-5, 0.9 * m.height)
                    .map_err(|(k, e)| (k, format!("{e} (a fraction of mesh.height)")));
                let cells = integer("mesh.fine_cells", m.fine_cells, 1, m.cells_y - 1);
                let grading = if m.grading == 1.0 {
                    Ok(())
                } else {
                    Err((
                        "mesh.grading".into(),
                        format!(
                            "{} with mesh.fine_height set: the fine layer and the cells above it \
                             replace the grading; leave mesh.grading at 1",
                            number(m.grading)
                        ),
                    ))
                };
                let ok = height.is_ok() && cells.is_ok() && grading.is_ok();
                check(height, &["mesh.height"]);
                check(cells, &["mesh.cells_y"]);
                check(grading, &["mesh.fine_height"]);
                ok
            };
            let mut stretch_ok = fine_ok;
            if fine_ok {
                let q = m.fine_layer_stretch().expect("a fine layer");
                if q > MAX_STRETCH {
                    stretch_ok = false;
                    // The cells above the layer that grow by at least 1 and at
                    // most MAX_STRETCH a cell.
                    let (dy, span) = (
                        m.fine_height / m.fine_cells as f64,
                        m.height - m.fine_height,
                    );
                    let most = ((span / dy).floor() as usize).min(100_000 - m.fine_cells);
                    // The growth falls as cells are added: bisect for the fewest.
                    let grows_slowly =
                        |k: usize| Axis::stretch(k, span, dy).is_some_and(|q| q <= MAX_STRETCH);
                    let (mut lo, mut fewest) = (1, most.max(1));
                    while lo < fewest {
                        let mid = lo + (fewest - lo) / 2;
                        if grows_slowly(mid) {
                            fewest = mid;
                        } else {
                            lo = mid + 1;
                        }
                    }
                    let growth = if q.is_finite() {
                        format!("grow by {q:.3} a cell")
                    } else {
                        "cannot grow: they would be finer than the layer's".into()
                    };
                    check(
                        Err((
                            "mesh.cells_y".into(),
                            format!(
                                "{}: its {} cells above the fine layer {growth}; valid: {} to {} \
                                 (cells above it growing by 1 to {MAX_STRETCH} a cell)",
                                m.cells_y,
                                m.cells_y - m.fine_cells,
                                m.fine_cells + fewest,
                                m.fine_cells + most
                            ),
                        )),
                        &["mesh.fine_cells", "mesh.fine_height", "mesh.height"],
                    );
                }
            }
            geometry_ok = stretch_ok;
        }
        // The bed is ~M/0.6 thick; the suspension of the settling stage ~M/0.55.
        check(
            open_range("bed.grain_volume", b.grain_volume, 0.0, 1.0),
            &[],
        );
        let volume_ok = open_range("", b.grain_volume, 0.0, 1.0).is_ok();
        if volume_ok && geometry_ok && top_ok {
            check(
                open_range(
                    "bed.grain_volume",
                    b.grain_volume,
                    0.0,
                    0.5 * m.height * b.phi_top,
                ),
                &["mesh.height", "bed.phi_top"],
            );
            // The static bed is built at φ ≥ φ_pl: the column must hold the
            // grains at the smallest plastic fraction tried.
            let phi_pl_low = b.phi_pl0.unwrap_or(dl.phi_pl_min);
            if pl_ok && phi_pl_low * m.height <= b.grain_volume {
                check(
                    Err((
                        "bed.grain_volume".into(),
                        format!(
                            "{} m does not fit in the column: at φ_pl = {phi_pl_low} it needs \
                             more than mesh.height = {} m",
                            b.grain_volume, m.height
                        ),
                    )),
                    &["mesh.height", "dilatancy.phi_pl_min", "bed.phi_pl0"],
                );
            }
        }
        let bed = b.grain_volume / 0.6;
        if geometry_ok && volume_ok {
            // The cells inside the bed, the partly covered one by its fraction.
            let cells: f64 = m
                .y_axis()
                .expect("geometry checked")
                .faces()
                .windows(2)
                .map(|w| ((bed - w[0]) / (w[1] - w[0])).clamp(0.0, 1.0))
                .sum();
            if cells < MIN_BED_CELLS {
                let need = (m.cells_y as f64 * MIN_BED_CELLS / cells.max(1e-3)).ceil();
                check(
                    Err((
                        "mesh.cells_y".into(),
                        format!(
                            "{} is too coarse: the bed (~{:.2} mm) spans only {cells:.1} \
                             cells; need at least {MIN_BED_CELLS} (mesh.cells_y >= {need})",
                            m.cells_y,
                            bed * 1e3
                        ),
                    )),
                    &["bed.grain_volume", "mesh.height", "mesh.grading"],
                );
            }
        }
        if volume_ok && real("", p.d, 2e-5, 2e-3).is_ok() && p.d > bed {
            check(
                Err((
                    "physics.d".into(),
                    format!("{} m is larger than the bed ({bed:.2e} m)", p.d),
                )),
                &["bed.grain_volume"],
            );
        }
        let t = &self.time;
        check(real("time.end", t.end, 1e-9, 1e7), &[]);
        check(
            real("time.sample_interval", t.sample_interval, 1e-6, 1e6),
            &[],
        );
        check(
            real("time.checkpoint_interval", t.checkpoint_interval, 1e-6, 1e7),
            &[],
        );
        check(
            real("time.field_interval", t.field_interval, 1e-6, 1e7),
            &[],
        );
        for (k, &tp) in t.profiles.iter().enumerate() {
            if !(tp.is_finite() && tp >= 0.0) {
                check(
                    Err((
                        "time.profiles".into(),
                        format!(
                            "entry {} = {tp} is out of range: valid numbers >= 0 \
                             (times after the tilt, s)",
                            k + 1
                        ),
                    )),
                    &[],
                );
            }
        }
        if !valid_name(&self.name) {
            check(
                Err((
                    "name".into(),
                    format!(
                        "{:?} is not a valid run name: it names the directory runs/<name>, so it \
                         must be one path component of letters, digits and {NAME_PUNCTUATION} \
                         (not starting with '.', at most {MAX_NAME} characters)",
                        self.name
                    ),
                )),
                &[],
            );
        }
        for (key, message) in self.solver.validate() {
            check(Err((key, message)), &[]);
        }
        out
    }

    /// Things in a valid case that will not happen as written: output
    /// requests that are dropped, a fine layer below the bed's top.
    pub fn warnings(&self) -> Vec<String> {
        let mut out = Vec::new();
        let t = &self.time;
        let late: Vec<String> = t
            .profiles
            .iter()
            .enumerate()
            .filter(|(_, tp)| tp.is_finite() && **tp > t.end)
            .map(|(k, tp)| format!("entry {} = {tp} s", k + 1))
            .collect();
        if !late.is_empty() {
            out.push(format!(
                "time.profiles: {} after time.end = {} s: not written",
                late.join(", "),
                t.end
            ));
        }
        // The settled bed's top, at the packing it is built with (the
        // plastic fraction when only that is given, a little looser).
        let m = &self.mesh;
        let packing = self.bed.phi0.or(self.bed.phi_pl0).unwrap_or(DEFAULT_PHI0);
        let bed = self.bed.grain_volume / packing;
        if m.fine_height > 0.0 && m.fine_height < bed {
            out.push(format!(
                "mesh.fine_height: {} m is below the settled bed's top (~{:.2} mm): the bed \
                 surface lies in the cells growing above the fine layer",
                number(m.fine_height),
                bed * 1e3
            ));
        }
        out
    }

    /// Bed-normal and down-slope gravity after the tilt, [g_x, g_y].
    pub fn tilted_gravity(&self) -> [f64; 2] {
        let th = self.physics.slope_deg.to_radians();
        let g = self.physics.gravity;
        [g * th.sin(), -g * th.cos()]
    }
}

fn open_range(key: &str, v: f64, lo: f64, hi: f64) -> Check {
    if v.is_finite() && v > lo && v < hi {
        Ok(())
    } else {
        Err((
            key.into(),
            format!(
                "{} is out of range: valid numbers in ({}, {})",
                number(v),
                number(lo),
                number(hi)
            ),
        ))
    }
}

/// A validation problem: the key it is reported on and the other keys the
/// check read (an override of any of them is named in the error).
struct Problem {
    key: String,
    message: String,
    depends: Vec<String>,
}

/// Largest growth of one cell to the next above a fine layer
/// (`mesh.fine_height`).
pub const MAX_STRETCH: f64 = 1.3;

/// Largest K2 accepted with the printed closures (docs/NUMERICS.md §6 item 7).
pub const PAPER_K2_MAX: f64 = 10.0;

/// Steepest slope accepted \[degrees\].
pub const MAX_SLOPE_DEG: f64 = 40.0;

/// Longest run name.
pub const MAX_NAME: usize = 120;

/// Characters besides letters and digits allowed in a run name.
pub const NAME_PUNCTUATION: &str = "._-+=@,";

/// Whether `name` is a safe single path component.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || NAME_PUNCTUATION.contains(c))
}

/// `raw` made a valid run name: other characters become `_`, a leading
/// dot is dropped, an empty result is `case`.
pub fn sanitise_name(raw: &str) -> String {
    let mut s: String = raw
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || NAME_PUNCTUATION.contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    while s.starts_with('.') {
        s.remove(0);
    }
    s.truncate(MAX_NAME);
    if s.is_empty() { "case".into() } else { s }
}

/// Most wrong-type errors collected from one case.
const MAX_TYPE_ERRORS: usize = 64;

/// Removes a dotted key (e.g. `physics.slope_deg`, `time.profiles[2]` →
/// the whole array) from the table; false if it was not there.
fn remove_key(table: &mut toml::Table, dotted: &str) -> bool {
    let path: Vec<&str> = dotted
        .split('.')
        .map(|p| p.split('[').next().unwrap_or(p))
        .collect();
    let mut node = table;
    for part in &path[..path.len().saturating_sub(1)] {
        match node.get_mut(*part) {
            Some(toml::Value::Table(t)) => node = t,
            _ => return false,
        }
    }
    path.last().is_some_and(|last| node.remove(*last).is_some())
}

/// Errors in file order (errors without a line last, in finding order).
fn sorted(mut errors: Vec<CaseError>) -> CaseErrors {
    errors.sort_by_key(|e| e.line.unwrap_or(usize::MAX));
    CaseErrors(errors)
}

/// Every key a case may hold, as a TOML table (optional keys filled in).
fn schema() -> toml::Table {
    let mut c = Case::default();
    c.bed.phi0 = Some(DEFAULT_PHI0);
    c.bed.phi_pl0 = Some(0.5);
    c.dilatancy.delta_clip = Some(0.5);
    let r = Rheology::MONTELLA2021;
    c.rheology.mu_s = Some(r.mu_s);
    c.rheology.delta_mu = Some(r.delta_mu);
    c.rheology.i0 = Some(r.i0);
    c.rheology.phi_c = Some(r.phi_c);
    toml::Table::try_from(&c).expect("the case serialises")
}

/// Removes (and reports) the keys of `user` that `known` does not have.
fn remove_unknown_keys(
    user: &mut toml::Table,
    known: &toml::Table,
    prefix: &str,
    out: &mut Vec<(String, String)>,
) {
    let names: Vec<&str> = known.keys().map(String::as_str).collect();
    let mut unknown = Vec::new();
    for (k, v) in user.iter_mut() {
        let dotted = if prefix.is_empty() {
            k.clone()
        } else {
            format!("{prefix}.{k}")
        };
        match known.get(k) {
            None => unknown.push((k.clone(), dotted)),
            Some(toml::Value::Table(sub)) => {
                if let toml::Value::Table(t) = v {
                    remove_unknown_keys(t, sub, &dotted, out);
                }
            }
            Some(_) => {}
        }
    }
    for (k, dotted) in unknown {
        user.remove(&k);
        let message = if dotted == "sweep" {
            "a `[sweep]` table makes this file a sweep: run it with `dilatant sweep FILE` \
             (each point then runs as a case)"
                .to_string()
        } else {
            unknown_key_message(&k, &names)
        };
        out.push((dotted, message));
    }
}

fn unknown_key_message(bad: &str, candidates: &[&str]) -> String {
    let best = candidates
        .iter()
        .map(|c| (strsim::jaro_winkler(bad, c), *c))
        .fold((0.0, ""), |a, b| if b.0 > a.0 { b } else { a });
    let valid = candidates.join(", ");
    if best.0 > 0.75 {
        format!(
            "unknown key `{bad}` (did you mean `{}`?); valid keys here: {valid}",
            best.1
        )
    } else {
        format!("unknown key `{bad}`; valid keys here: {valid}")
    }
}

/// Serde's message, with a "did you mean" for a misspelt key.
fn explain_serde(message: &str) -> String {
    // "unknown field `slop_deg`, expected one of `slope_deg`, `gravity`, ..."
    let Some(rest) = message.strip_prefix("unknown field `") else {
        return plain_types(message);
    };
    let Some((bad, expected)) = rest.split_once('`') else {
        return plain_types(message);
    };
    let candidates: Vec<&str> = expected.split('`').skip(1).step_by(2).collect();
    unknown_key_message(bad, &candidates)
}

/// Serde's type names in words a case author uses.
fn plain_types(message: &str) -> String {
    let mut m = message.to_string();
    for (rust, plain) in [
        ("expected usize", "expected an integer >= 0"),
        ("expected u64", "expected an integer >= 0"),
        ("expected u32", "expected an integer >= 0"),
        ("expected i32", "expected an integer"),
        ("expected i64", "expected an integer"),
        ("expected f64", "expected a number"),
        ("floating point", "number"),
        ("expected a sequence", "expected a list, e.g. [1.0, 2.0]"),
    ] {
        m = m.replace(rust, plain);
    }
    m
}

/// Applies `KEY=VALUE` to the table; returns the dotted key.
fn apply_override(table: &mut toml::Table, item: &str) -> Result<String, CaseError> {
    let err = |key: Option<String>, message: String| CaseError {
        origin: "--set".into(),
        line: None,
        key,
        message,
    };
    let Some((key, raw)) = item.split_once('=') else {
        return Err(err(None, format!("`{item}` is not KEY=VALUE")));
    };
    let key = key.trim();
    let raw = raw.trim();
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(err(Some(key.into()), "empty key segment".into()));
    }
    // A TOML value, or else the bare word as a string.
    let value = format!("v = {raw}")
        .parse::<toml::Table>()
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()));
    let mut node = table;
    for part in &parts[..parts.len() - 1] {
        let entry = node
            .entry(part.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = match entry {
            toml::Value::Table(t) => t,
            _ => {
                return Err(err(
                    Some(key.into()),
                    format!("`{part}` is a value, not a table"),
                ));
            }
        };
    }
    let last = parts[parts.len() - 1];
    // bed.phi0 and bed.phi_pl0 are alternatives: one replaces the other.
    if parts.len() == 2 && parts[0] == "bed" {
        match last {
            "phi0" => {
                node.remove("phi_pl0");
            }
            "phi_pl0" => {
                node.remove("phi0");
            }
            _ => {}
        }
    }
    node.insert(last.to_string(), value);
    Ok(key.to_string())
}

/// Whether an error at `key` may come from one of the `--set` keys.
fn touches(overridden: &[String], key: &str) -> bool {
    overridden
        .iter()
        .any(|k| k == key || k.starts_with(&format!("{key}.")) || key.starts_with(&format!("{k}.")))
}

fn line_of_offset(src: &str, offset: usize) -> usize {
    src[..offset.min(src.len())].matches('\n').count() + 1
}

/// The line on which a dotted key is set, found by scanning `[table]`
/// headers and `key =` lines (also `table.key =` dotted forms).
pub fn line_of_key(src: &str, dotted: &str) -> Option<usize> {
    let (table, key) = match dotted.rsplit_once('.') {
        Some((t, k)) => (t, k),
        None => ("", dotted),
    };
    let mut current = String::new();
    let mut header_line = None;
    for (n, raw) in src.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with('[') {
            current = line
                .trim_start_matches('[')
                .split(']')
                .next()
                .unwrap_or("")
                .trim()
                .to_string();
            if current == dotted {
                header_line = Some(n + 1);
            }
            continue;
        }
        let Some((lhs, _)) = line.split_once('=') else {
            continue;
        };
        let lhs: String = lhs.chars().filter(|c| !c.is_whitespace()).collect();
        let full = if current.is_empty() {
            lhs.clone()
        } else {
            format!("{current}.{lhs}")
        };
        if full == dotted || (current == table && lhs == key) {
            return Some(n + 1);
        }
    }
    header_line
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(src: &str) -> Result<Case, CaseErrors> {
        Case::parse(src, "test.toml", "test", &[])
    }

    #[test]
    fn a_fine_layer_below_the_bed_top_is_warned_of() {
        let box_case = |h: f64| {
            Case::parse(
                "",
                "t",
                "t",
                &[
                    "mesh.grading=1".into(),
                    "mesh.cells_y=90".into(),
                    "mesh.fine_cells=60".into(),
                    format!("mesh.fine_height={h}"),
                ],
            )
            .unwrap()
        };
        // The default bed: 3.05 mm of grains at φ0 = 0.592, 5.15 mm thick.
        let thin = box_case(0.004).warnings();
        assert_eq!(thin.len(), 1, "{thin:?}");
        assert!(
            thin[0].starts_with("mesh.fine_height: 0.004 m"),
            "{}",
            thin[0]
        );
        assert!(thin[0].contains("5.15 mm"), "{}", thin[0]);
        assert!(box_case(0.008).warnings().is_empty());
    }

    #[test]
    fn empty_file_is_the_paper_reference() {
        let c = parse("").unwrap();
        assert_eq!(c.bed.phi0, Some(0.592));
        assert_eq!(c.closures(), Closures::montella2021());
        assert_eq!(c.name, "test");
    }

    #[test]
    fn resolved_case_round_trips() {
        let c = parse("[bed]\nphi_pl0 = 0.55\nphi0 = 0.59\n");
        assert!(c.is_err());
        let c = Case::parse("", "t", "t", &["bed.phi_pl0=0.55".into()]).unwrap();
        assert_eq!(c.bed.phi0, None);
        let again = parse(&c.to_toml()).unwrap();
        assert_eq!(c, again);
    }

    #[test]
    fn set_accepts_bare_words_and_toml() {
        for v in ["paper", "\"paper\""] {
            let c = Case::parse("", "t", "t", &[format!("closures={v}")]).unwrap();
            assert_eq!(c.closures, ClosureSet::Paper);
        }
        let c = Case::parse("", "t", "t", &["physics.slope_deg=28".into()]).unwrap();
        assert_eq!(c.physics.slope_deg, 28.0);
    }

    #[test]
    fn unknown_key_suggests_the_closest() {
        let e = parse("[physics]\n\nslop_deg = 25\n").unwrap_err();
        assert_eq!(e.0.len(), 1);
        assert_eq!(e.0[0].line, Some(3));
        assert!(e.0[0].message.contains("did you mean `slope_deg`"), "{e}");
    }

    #[test]
    fn every_error_is_reported_at_once() {
        let src =
            "[physics]\nslop_deg = 25\nnu_f = -1\n[mesh]\ncells_y = 0\n[time]\nend = -1\nfoo = 1\n";
        let e = parse(src).unwrap_err();
        let keys: Vec<&str> = e.0.iter().filter_map(|e| e.key.as_deref()).collect();
        assert_eq!(
            keys,
            [
                "physics.slop_deg",
                "physics.nu_f",
                "mesh.cells_y",
                "time.end",
                "time.foo"
            ],
            "{e}"
        );
        let lines: Vec<usize> = e.0.iter().filter_map(|e| e.line).collect();
        assert_eq!(lines, [2, 3, 5, 7, 8]);
        // Several wrong types at once.
        let e = parse("[physics]\nslope_deg = \"x\"\n[mesh]\ncells_y = 1.5\n").unwrap_err();
        let keys: Vec<&str> = e.0.iter().filter_map(|e| e.key.as_deref()).collect();
        assert_eq!(keys, ["physics.slope_deg", "mesh.cells_y"], "{e}");
    }

    #[test]
    fn line_of_key_handles_tables_and_dotted_keys() {
        let src = "name = \"x\"\n[bed]\nphi0 = 0.5\n[mesh]\ncells_y = 3\n";
        assert_eq!(line_of_key(src, "bed.phi0"), Some(3));
        assert_eq!(line_of_key(src, "mesh.cells_y"), Some(5));
        assert_eq!(line_of_key(src, "name"), Some(1));
        assert_eq!(line_of_key("bed.phi0 = 1", "bed.phi0"), Some(1));
    }
}
