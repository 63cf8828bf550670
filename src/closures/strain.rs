//! Strain-rate tensor norm ‖D‖ = sqrt(2 D:D) and deviatoric parts.
//!
//! With D = sym(∇u) and a flat span-wise axis (D_zz = D_xz = D_yz = 0):
//! - `Full` (SedFoam):    ‖D‖² = 2 (D_xx² + D_yy² + 2 D_xy²)
//! - `Deviatoric` (paper, eq. 2.3): the same for dev D = D - tr(D)/3 I,
//!   ‖dev D‖² = 2 ((D_xx - t/3)² + (D_yy - t/3)² + (t/3)² + 2 D_xy²), t = D_xx + D_yy.
//!
//! In simple shear both give ‖D‖ = |∂u_x/∂y|.
//!
//! [`norm_3d`] takes all six components (a 3-D grid); with
//! D_zz = D_xz = D_yz = 0 it is [`norm`].

/// Which strain-rate tensor the norm is taken of.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StrainRate {
    Full,
    Deviatoric,
}

impl StrainRate {
    pub fn name(self) -> &'static str {
        match self {
            StrainRate::Full => "full",
            StrainRate::Deviatoric => "deviatoric",
        }
    }
}

/// ‖D‖ and its partials with respect to (D_xx, D_yy, D_xy).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Norm {
    pub value: f64,
    /// ∂‖D‖/∂D_xx, ∂‖D‖/∂D_yy, ∂‖D‖/∂D_xy; zero where ‖D‖ = 0.
    pub d: [f64; 3],
}

/// Evaluates the norm for the chosen tensor.
pub fn norm(kind: StrainRate, dxx: f64, dyy: f64, dxy: f64) -> Norm {
    let (sq, grad_sq) = match kind {
        StrainRate::Full => (
            2.0 * (dxx * dxx + dyy * dyy + 2.0 * dxy * dxy),
            [4.0 * dxx, 4.0 * dyy, 8.0 * dxy],
        ),
        StrainRate::Deviatoric => {
            let t3 = (dxx + dyy) / 3.0;
            let a = dxx - t3;
            let b = dyy - t3;
            // d(a²+b²+t3²)/d dxx = 2a(2/3) + 2b(-1/3) + 2 t3 (1/3) = 2a (dxx - t3 ... ) = 2 a.
            // The same identity gives 2 b for dyy (dev is a projection).
            (
                2.0 * (a * a + b * b + t3 * t3 + 2.0 * dxy * dxy),
                [4.0 * a, 4.0 * b, 8.0 * dxy],
            )
        }
    };
    let value = sq.sqrt();
    if value == 0.0 {
        return Norm { value, d: [0.0; 3] };
    }
    let s = 0.5 / value;
    Norm {
        value,
        d: [grad_sq[0] * s, grad_sq[1] * s, grad_sq[2] * s],
    }
}

/// ‖D‖ and its partials with respect to the six components of D, ordered
/// (D_xx, D_yy, D_zz, D_xy, D_xz, D_yz).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Norm3d {
    pub value: f64,
    /// Partials in the order of the components; zero where ‖D‖ = 0.
    pub d: [f64; 6],
}

/// Evaluates the norm of a full 3-D strain-rate tensor `c` = (D_xx, D_yy,
/// D_zz, D_xy, D_xz, D_yz).
pub fn norm_3d(kind: StrainRate, c: [f64; 6]) -> Norm3d {
    let t3 = match kind {
        StrainRate::Full => 0.0,
        StrainRate::Deviatoric => (c[0] + c[1] + c[2]) / 3.0,
    };
    // The normal parts less t/3 (dev is a projection, so the partials of
    // Σ (D_nn - t/3)² are 2 (D_nn - t/3), as in `norm`).
    let a = [c[0] - t3, c[1] - t3, c[2] - t3];
    let sq = 2.0 * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
        + 4.0 * (c[3] * c[3] + c[4] * c[4] + c[5] * c[5]);
    let value = sq.sqrt();
    if value == 0.0 {
        return Norm3d { value, d: [0.0; 6] };
    }
    let s = 0.5 / value;
    Norm3d {
        value,
        d: [
            4.0 * a[0] * s,
            4.0 * a[1] * s,
            4.0 * a[2] * s,
            8.0 * c[3] * s,
            8.0 * c[4] * s,
            8.0 * c[5] * s,
        ],
    }
}

/// Deviatoric normal components of a 3-D tensor, D_nn - t/3, as linear
/// maps: row n holds the coefficients of (D_xx, D_yy, D_zz).
pub const DEV_3D: [[f64; 3]; 3] = [
    [2.0 / 3.0, -1.0 / 3.0, -1.0 / 3.0],
    [-1.0 / 3.0, 2.0 / 3.0, -1.0 / 3.0],
    [-1.0 / 3.0, -1.0 / 3.0, 2.0 / 3.0],
];

/// Deviatoric normal components (D_xx - t/3, D_yy - t/3) as linear maps:
/// returns the coefficients of (D_xx, D_yy) for each.
pub const DEV_XX: [f64; 2] = [2.0 / 3.0, -1.0 / 3.0];
pub const DEV_YY: [f64; 2] = [-1.0 / 3.0, 2.0 / 3.0];

#[cfg(test)]
mod tests {
    use super::*;
    use crate::closures::testing::{close, close_scaled, fd};
    use proptest::prelude::*;

    #[test]
    fn simple_shear_is_shear_rate() {
        for kind in [StrainRate::Full, StrainRate::Deviatoric] {
            close(
                norm(kind, 0.0, 0.0, 0.5 * 0.3).value,
                0.3,
                1e-14,
                "simple shear",
            );
        }
    }

    #[test]
    fn uniaxial_compaction() {
        // D = diag(0, e): full 2e², deviatoric (4/3) e².
        let e = 0.1f64;
        close(
            norm(StrainRate::Full, 0.0, e, 0.0).value,
            (2.0f64).sqrt() * e,
            1e-14,
            "full",
        );
        close(
            norm(StrainRate::Deviatoric, 0.0, e, 0.0).value,
            (4.0f64 / 3.0).sqrt() * e,
            1e-14,
            "dev",
        );
    }

    #[test]
    fn the_3d_norm_of_a_plane_tensor_is_the_plane_norm() {
        for kind in [StrainRate::Full, StrainRate::Deviatoric] {
            let (dxx, dyy, dxy) = (0.3, -0.7, 0.2);
            let plane = norm(kind, dxx, dyy, dxy);
            let full = norm_3d(kind, [dxx, dyy, 0.0, dxy, 0.0, 0.0]);
            close(full.value, plane.value, 1e-14, "value");
            for (a, b) in [(0, 0), (1, 1), (3, 2)] {
                close(full.d[a], plane.d[b], 1e-14, "partial");
            }
        }
    }

    #[test]
    fn the_3d_norm_does_not_depend_on_the_axes() {
        // Simple shear in each plane, and compaction along each axis.
        for kind in [StrainRate::Full, StrainRate::Deviatoric] {
            let shear = norm_3d(kind, [0.0, 0.0, 0.0, 0.15, 0.0, 0.0]).value;
            for s in [3, 4, 5] {
                let mut c = [0.0; 6];
                c[s] = 0.15;
                close(norm_3d(kind, c).value, shear, 1e-14, "shear");
            }
            let compaction = norm_3d(kind, [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]).value;
            for n in [1, 2] {
                let mut c = [0.0; 6];
                c[n] = 0.1;
                close(norm_3d(kind, c).value, compaction, 1e-14, "compaction");
            }
        }
        // An isotropic expansion has no deviatoric part.
        let iso = norm_3d(StrainRate::Deviatoric, [0.2, 0.2, 0.2, 0.0, 0.0, 0.0]);
        close_scaled(iso.value, 0.0, 1e-14, 0.2, "isotropic");
    }

    proptest! {
        #[test]
        fn partials_3d(c in proptest::array::uniform6(-1.0f64..1.0), dev in proptest::bool::ANY) {
            let kind = if dev { StrainRate::Deviatoric } else { StrainRate::Full };
            let n = norm_3d(kind, c);
            prop_assume!(n.value > 1e-3);
            for k in 0..6 {
                let at = |v: f64| {
                    let mut c = c;
                    c[k] = v;
                    norm_3d(kind, c).value
                };
                close_scaled(n.d[k], fd(at, c[k]), 1e-5, 1.0, "component");
            }
        }

        #[test]
        fn partials(dxx in -1.0f64..1.0, dyy in -1.0f64..1.0, dxy in -1.0f64..1.0, dev in proptest::bool::ANY) {
            let kind = if dev { StrainRate::Deviatoric } else { StrainRate::Full };
            let n = norm(kind, dxx, dyy, dxy);
            prop_assume!(n.value > 1e-3);
            // The gradient of a norm has magnitude O(1): compare on that scale.
            close_scaled(n.d[0], fd(|x| norm(kind, x, dyy, dxy).value, dxx), 1e-5, 1.0, "dxx");
            close_scaled(n.d[1], fd(|x| norm(kind, dxx, x, dxy).value, dyy), 1e-5, 1.0, "dyy");
            close_scaled(n.d[2], fd(|x| norm(kind, dxx, dyy, x).value, dxy), 1e-5, 1.0, "dxy");
        }
    }
}
