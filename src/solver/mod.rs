//! Discretisation, Newton solver and time integration.

pub mod discretisation;
pub mod init;
pub mod layout;
pub mod lin;
pub mod stepper;
