//! Drivers: the PiPER CAN protocol codec, bus transports, arm drivers and cameras.

pub mod protocol;
