//! Hardware-in-the-loop mock: simulated PiPER followers and leaders that speak the real CAN protocol, with fault injection.
