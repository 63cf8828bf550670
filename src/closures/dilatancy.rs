//! Dilatancy: critical fraction, dilatancy coefficient, plastic-fraction source.
//!
//! φ_∞  = φc / (1 + sqrt(I_v))                         eq. (2.14)
//! δ    = clip(K1 (φ - φ_∞), -δ_max, δ_max)            eq. (2.22)
//! ∂φ_pl/∂t + u^s·∇φ_pl = -φ_pl δ ‖D^s‖                eq. (2.21)
//! with φ_pl kept in [φ_pl,min, φ_pl,max] = [0.48, 0.585] (SedFoam clips it
//! after each step). I_v in φ_∞ uses the total particle pressure, floored at
//! `phi_inf_p_floor` (1e-6 Pa in SedFoam's later versions, 0.5 Pa in its first).
//!
//! The clip is imposed inside the equation, not after the step: a source
//! that drives φ_pl out of its range is multiplied by the gate
//! g(ξ) = ξ (2 - ξ) for ξ < 1 (1 beyond), ξ = distance to the bound /
//! [`CLIP_WIDTH`]. φ_pl then relaxes onto the bound smoothly (rate
//! |source| / CLIP_WIDTH) and stays there, the limit of the clipped ODE,
//! while a step-wise clip makes the time-stepping error O(1) wherever the
//! bound is active (docs/NUMERICS.md §6 item 6).

/// Width of the gate that imposes the φ_pl clip [-].
pub const CLIP_WIDTH: f64 = 1e-3;

/// Gate g(ξ) = ξ (2 - ξ) for ξ < 1, else 1, and its derivative; C¹ at ξ = 1,
/// and restoring (negative) below ξ = 0.
fn gate(xi: f64) -> (f64, f64) {
    if xi >= 1.0 {
        (1.0, 0.0)
    } else {
        (xi * (2.0 - xi), 2.0 - 2.0 * xi)
    }
}

use super::Rheology;

/// Parameters of the dilatancy model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dilatancy {
    /// K1 of eq. (2.22).
    pub k1: f64,
    /// K2 of eq. (2.23).
    pub k2: f64,
    /// Bound on |δ| (0.5 in SedFoam, 0.9 in the paper's text).
    pub delta_clip: f64,
    /// Lower clip of φ_pl.
    pub phi_pl_min: f64,
    /// Upper clip of φ_pl.
    pub phi_pl_max: f64,
    /// Floor on P inside I_v of φ_∞ \[Pa\].
    pub phi_inf_p_floor: f64,
}

/// Critical fraction and dilatancy coefficient at one point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Delta {
    /// φ_∞ [-].
    pub phi_inf: f64,
    /// δ [-].
    pub value: f64,
    /// Whether the ±δ_max clip is active.
    pub clipped: bool,
}

/// Plastic-fraction source -φ_pl δ ‖D‖ and partials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Source {
    /// Source [s^-1].
    pub value: f64,
    pub d_phi: f64,
    pub d_phi_pl: f64,
    pub d_strain: f64,
    pub d_p: f64,
}

impl Dilatancy {
    /// φ_∞ and δ for a given φ, ‖D‖ and P.
    pub fn delta(&self, rheology: &Rheology, eta_f: f64, phi: f64, strain: f64, p: f64) -> Delta {
        let iv = eta_f * strain / p.max(self.phi_inf_p_floor);
        let phi_inf = rheology.phi_inf(iv);
        let raw = self.k1 * (phi - phi_inf);
        let value = raw.clamp(-self.delta_clip, self.delta_clip);
        Delta {
            phi_inf,
            value,
            clipped: value != raw,
        }
    }

    /// Eq. (2.21) right-hand side with its partials.
    ///
    /// ‖D‖ ∂δ/∂‖D‖ and ‖D‖ ∂δ/∂P are finite at ‖D‖ = 0 although ∂φ_∞/∂I_v is
    /// not; they are evaluated in that product form.
    pub fn source(
        &self,
        rheology: &Rheology,
        eta_f: f64,
        phi: f64,
        phi_pl: f64,
        strain: f64,
        p: f64,
    ) -> Source {
        let delta = self.delta(rheology, eta_f, phi, strain, p);
        let floored = p < self.phi_inf_p_floor;
        let p_eff = p.max(self.phi_inf_p_floor);
        let sqrt_iv = (eta_f * strain / p_eff).sqrt();
        let one = 1.0 + sqrt_iv;
        // I_v dφ_∞/dI_v = -φc sqrt(I_v) / (2 (1 + sqrt(I_v))²).
        let iv_dphi_inf = -rheology.phi_c * sqrt_iv / (2.0 * one * one);
        let (d_delta_d_phi, strain_d_delta_d_strain, strain_d_delta_d_p) = if delta.clipped {
            (0.0, 0.0, 0.0)
        } else {
            let d_p = if floored {
                0.0
            } else {
                // ∂δ/∂P = -K1 dφ_∞/dI_v · (-I_v/P).
                self.k1 * iv_dphi_inf / p_eff
            };
            (self.k1, -self.k1 * iv_dphi_inf, strain * d_p)
        };
        let raw = Source {
            value: -phi_pl * delta.value * strain,
            d_phi: -phi_pl * strain * d_delta_d_phi,
            d_phi_pl: -delta.value * strain,
            d_strain: -phi_pl * (delta.value + strain_d_delta_d_strain),
            d_p: -phi_pl * strain_d_delta_d_p,
        };
        self.gated(raw, phi_pl)
    }

    /// The source with the clip imposed: a source towards a bound is gated
    /// off as φ_pl reaches it (module documentation).
    fn gated(&self, raw: Source, phi_pl: f64) -> Source {
        // Distance to the bound the source drives towards, and its sign
        // in φ_pl.
        let (xi, d_xi) = if raw.value < 0.0 {
            ((phi_pl - self.phi_pl_min) / CLIP_WIDTH, 1.0 / CLIP_WIDTH)
        } else {
            ((self.phi_pl_max - phi_pl) / CLIP_WIDTH, -1.0 / CLIP_WIDTH)
        };
        let (g, dg) = gate(xi);
        if dg == 0.0 {
            return raw;
        }
        Source {
            value: raw.value * g,
            d_phi: raw.d_phi * g,
            d_phi_pl: raw.d_phi_pl * g + raw.value * dg * d_xi,
            d_strain: raw.d_strain * g,
            d_p: raw.d_p * g,
        }
    }

    /// The SedFoam clip of φ_pl (a safeguard after the step; the gate keeps
    /// φ_pl in range).
    pub fn clip_phi_pl(&self, phi_pl: f64) -> f64 {
        phi_pl.clamp(self.phi_pl_min, self.phi_pl_max)
    }
}

#[cfg(test)]
mod tests {
    use crate::closures::Closures;
    use crate::closures::testing::{close, fd};
    use proptest::prelude::*;

    #[test]
    fn paper_delta_for_dense_bed() {
        // Paper §3.4: δ = 0.028 for φ0 = 0.592 at rest (φ_∞ = φc).
        let c = Closures::montella2021();
        let d = c
            .dilatancy
            .delta(&c.rheology, c.material.eta_f(), 0.592, 0.0, 40.0);
        close(d.value, 0.028, 1e-9, "delta");
    }

    #[test]
    fn phi_inf_inverts_paper_iv_law() {
        // (2.9): I_v = (1 - φc/φ)² at φ = φ_∞.
        let c = Closures::montella2021();
        let (strain, p) = (0.05, 10.0);
        let iv = c.viscous_number(strain, p);
        let phi_inf = c
            .dilatancy
            .delta(&c.rheology, c.material.eta_f(), 0.5, strain, p)
            .phi_inf;
        close(
            (1.0 - c.rheology.phi_c / phi_inf).powi(2),
            iv,
            1e-12,
            "(2.9)",
        );
    }

    #[test]
    fn clip_is_imposed_by_the_gate() {
        // Dense and sheared (δ > 0): the source drives φ_pl down, to 0.48.
        let c = Closures::montella2021();
        let d = &c.dilatancy;
        let (phi, strain, p) = (0.59, 1.0, 5.0);
        let far = c.plastic_source(phi, 0.5, strain, p).value;
        assert!(far < 0.0);
        let at = c.plastic_source(phi, d.phi_pl_min, strain, p).value;
        assert_eq!(at, 0.0, "no source at the bound");
        let near = c.plastic_source(phi, d.phi_pl_min + 0.5 * super::CLIP_WIDTH, strain, p);
        assert!(
            near.value < 0.0 && near.value > far,
            "gated towards the bound"
        );
        let below = c.plastic_source(phi, d.phi_pl_min - 1e-4, strain, p).value;
        assert!(below > 0.0, "restoring below the bound");
        // Loose (δ < 0): the source drives φ_pl up, to 0.585.
        let phi = 0.5;
        assert!(c.plastic_source(phi, 0.55, strain, p).value > 0.0);
        assert_eq!(c.plastic_source(phi, d.phi_pl_max, strain, p).value, 0.0);
        assert!(c.plastic_source(phi, d.phi_pl_max + 1e-4, strain, p).value < 0.0);
    }

    proptest! {
        #[test]
        fn delta_bounded_and_sign_follows_packing(
            phi in 0.0f64..0.62, strain in 0.0f64..1.0, p in 1e-6f64..100.0
        ) {
            let c = Closures::montella2021();
            let d = c.dilatancy.delta(&c.rheology, c.material.eta_f(), phi, strain, p);
            prop_assert!(d.value.abs() <= c.dilatancy.delta_clip);
            prop_assert!(d.phi_inf <= c.rheology.phi_c && d.phi_inf > 0.0);
            prop_assert_eq!(d.value > 0.0, phi > d.phi_inf);
        }

        #[test]
        fn source_partials(
            phi in 0.5f64..0.6, phi_pl in 0.48f64..0.585, strain in 1e-4f64..1.0, p in 0.1f64..50.0
        ) {
            let c = Closures::montella2021();
            let s = c.plastic_source(phi, phi_pl, strain, p);
            prop_assume!(!c.dilatancy.delta(&c.rheology, c.material.eta_f(), phi, strain, p).clipped);
            close(s.d_phi, fd(|x| c.plastic_source(x, phi_pl, strain, p).value, phi), 1e-5, "d_phi");
            close(s.d_phi_pl, fd(|x| c.plastic_source(phi, x, strain, p).value, phi_pl), 1e-5, "d_phi_pl");
            close(s.d_strain, fd(|x| c.plastic_source(phi, phi_pl, x, p).value, strain), 1e-4, "d_strain");
            close(s.d_p, fd(|x| c.plastic_source(phi, phi_pl, strain, x).value, p), 1e-4, "d_p");
        }
    }
}
