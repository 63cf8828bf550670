//! `dilatant`: immersed granular flows with dilatancy.
//!
//! The two-fluid model of Montellà, Chauchat, Chareyre, Bonamy & Hsu,
//! J. Fluid Mech. 925 A13 (2021).

#![allow(clippy::needless_range_loop)]

pub mod closures;
