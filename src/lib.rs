//! `dilatant`: immersed granular flows with dilatancy.
//!
//! The two-fluid model of Montellà, Chauchat, Chareyre, Bonamy & Hsu,
//! J. Fluid Mech. 925 A13 (2021), solved implicitly on a staggered
//! finite-volume grid. See `docs/NUMERICS.md` for the discretisation.

// Numerical kernels index several arrays with one loop variable, as the
// equations do; iterator chains would hide that.
#![allow(clippy::needless_range_loop)]

pub mod case;
pub mod closures;
pub mod diagnostics;
pub mod driver;
pub mod fmt;
pub mod linalg;
pub mod mesh;
pub mod numerics;
pub mod output;
pub mod plot;
pub mod plot_run;
pub mod reproduce;
pub mod results;
pub mod runner;
pub mod sampling;
pub mod simulation;
pub mod solver;
pub mod steady;
pub mod sweep;
pub mod vtk;
