//! Point-wise physics of Montellà et al. (2021), J. Fluid Mech. 925 A13.
//!
//! Every closure reads a few cell quantities and returns numbers: its value and
//! the partial derivatives the Newton solver needs. No closure sees a grid, a
//! loop or an allocation. Equation numbers (2.x) are the paper's; where the
//! SedFoam implementation behind the published figures differs from the print,
//! both forms exist (see docs/MODEL.md §3) and [`Form`] selects one.
//!
//! Units are SI throughout: Pa, m, s, kg m^-3, m^2 s^-1.

pub mod contact_pressure;
pub mod dilatancy;
pub mod drag;
pub mod fluid_stress;
pub mod friction;
pub mod shear_pressure;
pub mod strain;

pub use contact_pressure::ContactPressure;
pub use dilatancy::Dilatancy;
pub use friction::Rheology;
pub use strain::StrainRate;

/// Which of the two published variants a closure follows.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Form {
    /// SedFoam's implementation, which produced the paper's figures (default).
    Sedfoam,
    /// The equation as printed in the paper.
    Paper,
}

impl Form {
    pub fn name(self) -> &'static str {
        match self {
            Form::Sedfoam => "sedfoam",
            Form::Paper => "paper",
        }
    }
}

/// Material constants of the grain–fluid pair (paper table 2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Grain density ρs [kg m^-3].
    pub rho_s: f64,
    /// Fluid density ρf [kg m^-3].
    pub rho_f: f64,
    /// Fluid kinematic viscosity νf [m^2 s^-1].
    pub nu_f: f64,
    /// Grain diameter d \[m\].
    pub d: f64,
}

impl Material {
    /// Fluid dynamic viscosity η = ρf νf [Pa s].
    pub fn eta_f(&self) -> f64 {
        self.rho_f * self.nu_f
    }

    /// Buoyant density ρs - ρf [kg m^-3].
    pub fn delta_rho(&self) -> f64 {
        self.rho_s - self.rho_f
    }
}

/// Every closure parameter and choice, resolved from a case file.
///
/// This is the whole constitutive model: the solver evaluates closures only
/// through the methods of this struct.
#[derive(Clone, Debug, PartialEq)]
pub struct Closures {
    pub material: Material,
    pub rheology: Rheology,
    pub contact: ContactPressure,
    pub dilatancy: Dilatancy,
    /// Drag law: Ergun–Gidaspow (SedFoam) or eq. (2.6).
    pub drag: Form,
    /// Fluid shear stress: Boyer et al. as coded in SedFoam, or eq. (2.7).
    pub fluid_stress: Form,
    /// Steady shear-induced pressure: SedFoam's φ_mG form, or eq. (2.15)
    /// regularised above φc - 0.01 ([`shear_pressure`]).
    pub shear_pressure: Form,
    /// Strain-rate norm used in μ(I_v), ν^s, p_∞ and the dilatancy sources.
    pub strain_rate: StrainRate,
    /// Permeability factor f_k: the drag coefficient is divided by it.
    pub permeability_factor: f64,
    /// Cap on the frictional viscosity, and on the fluid effective viscosity [m^2 s^-1].
    pub nu_max: f64,
    /// Regularisation rate λr of eq. (2.13) [s^-1].
    pub lambda_r: f64,
    /// Floor on the total particle pressure, P_min \[Pa\].
    pub p_min: f64,
    /// Packing fraction φ_mG of SedFoam's fluid viscosity and p_∞ forms.
    pub phi_mg: f64,
}

impl Closures {
    /// The paper's parameters (tables 2–3, "present model") with SedFoam's forms.
    pub fn montella2021() -> Self {
        Closures {
            material: Material {
                rho_s: 2500.0,
                rho_f: 1041.0,
                nu_f: 9.2e-5,
                d: 160e-6,
            },
            rheology: Rheology::MONTELLA2021,
            contact: ContactPressure {
                e_modulus: 0.2,
                phi_rcp: 0.625,
                gap_floor: 1e-3,
            },
            dilatancy: Dilatancy {
                k1: 4.0,
                k2: 1.0,
                delta_clip: 0.5,
                phi_pl_min: 0.48,
                phi_pl_max: 0.585,
                phi_inf_p_floor: 1e-6,
            },
            drag: Form::Sedfoam,
            fluid_stress: Form::Sedfoam,
            shear_pressure: Form::Sedfoam,
            strain_rate: StrainRate::Full,
            permeability_factor: 1.0,
            nu_max: 1.0,
            lambda_r: 1e-6,
            p_min: 1e-6,
            phi_mg: 0.62,
        }
    }

    /// Whether the equations of grain-free fluid (φ → 0) are linear in the
    /// velocities: SedFoam's drag vanishes with φ there (only the solver's
    /// constant floor is left), the paper's keeps its inertial part
    /// 1.75 ρf |u^f - u^s| / ((1-φ) d), quadratic in the ghost slip.
    pub fn clear_fluid_is_linear(&self) -> bool {
        self.drag == Form::Sedfoam
    }

    /// Drag coefficient β_d(φ, |u^f - u^s|) and its partials; see [`drag`].
    pub fn drag(&self, phi: f64, slip: f64) -> drag::Drag {
        drag::drag(
            self.drag,
            &self.material,
            self.permeability_factor,
            phi,
            slip,
        )
    }

    /// Contact pressure p_c(φ, φ_pl), eq. (2.18), and its partials.
    pub fn contact_pressure(&self, phi: f64, phi_pl: f64) -> contact_pressure::Pc {
        self.contact.eval(phi, phi_pl)
    }

    /// Frictional viscosity ν^s(‖D‖, P), eq. (2.13) with the ν_max cap.
    pub fn solid_viscosity(&self, strain: f64, p: f64) -> friction::Viscosity {
        friction::solid_viscosity(
            &self.rheology,
            &self.material,
            self.lambda_r,
            self.nu_max,
            strain,
            p,
        )
    }

    /// Fluid effective dynamic viscosity η_eff with τ^f = 2 η_eff dev(D^f).
    pub fn fluid_viscosity(
        &self,
        phi: f64,
        solid_strain: f64,
        p: f64,
    ) -> fluid_stress::FluidViscosity {
        fluid_stress::fluid_viscosity(
            self.fluid_stress,
            &self.material,
            self.phi_mg,
            self.lambda_r,
            self.nu_max,
            phi,
            solid_strain,
            p,
        )
    }

    /// Steady shear-induced pressure p_∞(φ, ‖D‖).
    pub fn p_inf(&self, phi: f64, strain: f64) -> shear_pressure::PInf {
        let eta = self.material.eta_f();
        match self.shear_pressure {
            Form::Sedfoam => shear_pressure::p_inf_sedfoam(eta, self.phi_mg, phi, strain),
            Form::Paper => shear_pressure::p_inf_paper(eta, self.rheology.phi_c, phi, strain),
        }
    }

    /// Relaxation source of p_ss, eq. (2.23): K2 φ ‖D‖ (p_∞ - p_ss).
    pub fn shear_pressure_source(
        &self,
        phi: f64,
        strain: f64,
        p_ss: f64,
    ) -> shear_pressure::Source {
        shear_pressure::source(
            self.dilatancy.k2,
            self.p_inf(phi, strain),
            phi,
            strain,
            p_ss,
        )
    }

    /// Plastic-fraction source of eq. (2.21): -φ_pl δ ‖D‖.
    pub fn plastic_source(&self, phi: f64, phi_pl: f64, strain: f64, p: f64) -> dilatancy::Source {
        self.dilatancy.source(
            &self.rheology,
            self.material.eta_f(),
            phi,
            phi_pl,
            strain,
            p,
        )
    }

    /// Viscous number I_v = ρf νf ‖D‖ / P, eq. (2.8).
    pub fn viscous_number(&self, strain: f64, p: f64) -> f64 {
        self.material.eta_f() * strain / p.max(self.p_min)
    }
}

/// Clamp used by every closure that divides by 1 - φ.
pub(crate) const MIN_FLUID_FRACTION: f64 = 1e-6;

#[cfg(test)]
pub(crate) mod testing {
    /// Central finite difference of `f` at `x`.
    pub fn fd(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        fd_step(f, x, 1e-6 * x.abs().max(1e-6))
    }

    /// Central finite difference of `f` at `x` with step `h`.
    pub fn fd_step(f: impl Fn(f64) -> f64, x: f64, h: f64) -> f64 {
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    /// Asserts that `a` and `b` agree to a relative tolerance.
    pub fn close(a: f64, b: f64, rtol: f64, what: &str) {
        close_scaled(a, b, rtol, 0.0, what);
    }

    /// Asserts |a - b| <= rtol max(|a|, |b|, scale).
    pub fn close_scaled(a: f64, b: f64, rtol: f64, scale: f64, what: &str) {
        let scale = a.abs().max(b.abs()).max(scale).max(1e-300);
        assert!(
            (a - b).abs() <= rtol * scale,
            "{what}: analytic {a:e} vs finite difference {b:e}"
        );
    }
}
