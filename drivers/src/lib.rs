//! Drivers: the PiPER CAN protocol codec, bus transports, arm drivers and cameras.

pub mod arm;
pub mod bus;
pub mod camera;
pub mod leader;
pub mod protocol;
pub mod time;
