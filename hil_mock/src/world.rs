//! The simulated workcell: two followers and two leaders on their buses, contact detection, faults, and the frame log.
//!
//! The world owns the mock side of every bus and leaves hvla's side in a [`MemNetwork`] under the
//! bus names (`left`, `right`, `left_leader`, `right_leader`), so a config of `mem:left` finds it.
//! Call [`World::step`] after moving the clock: with a [`SimClock`](hvla_drivers::time::SimClock)
//! and the same seed and script, every run produces the same frames, byte for byte.

use std::sync::Arc;

use hvla_drivers::bus::{Bus, BusState, MemBus, MemEndpoint, MemNetwork};
use hvla_drivers::protocol::Frame;
use hvla_drivers::time::{Clock, MonoTime};

use crate::faults::{ArmFaults, ArmName, BusFaultCell, DaemonFaults, FaultSchedule, HostSideHook, MockSideHook};
use crate::firmware::{FollowerConfig, FollowerFirmware};
use crate::leader::{LeaderConfig, LeaderFirmware};

/// How the arms are wired.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Topology {
    /// One bus per arm: hvla closes the loop (teleop through the safety layer).
    #[default]
    BusPerArm,
    /// Firmware teleop: each leader shares its follower's bus and drives it directly; hvla only listens.
    SharedLeaderFollowerBus,
}

/// Decides whether the followers touch each other or the table. Implementations use the mock's own
/// geometry (by default hvla's capsules grown by 5 mm, configured separately), so that hvla's collision
/// checks are not compared against themselves.
pub trait ContactModel: Send {
    /// Contact of the left and right follower at their physical joint angles.
    fn contacts(&mut self, left_q_rad: &[f64; 6], right_q_rad: &[f64; 6]) -> [bool; 2];
}

/// Settings of the world.
pub struct WorldConfig {
    pub seed: u64,
    pub left: FollowerConfig,
    pub right: FollowerConfig,
    pub left_leader: Option<LeaderConfig>,
    pub right_leader: Option<LeaderConfig>,
    pub topology: Topology,
    /// Frames each ring holds.
    pub ring_capacity: usize,
    /// Keep every frame on every bus (determinism checks, reports).
    pub log_frames: bool,
    pub contact: Option<Box<dyn ContactModel>>,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            seed: 0,
            left: FollowerConfig::default(),
            right: FollowerConfig::default(),
            left_leader: Some(LeaderConfig::default()),
            right_leader: Some(LeaderConfig::default()),
            topology: Topology::BusPerArm,
            ring_capacity: 4096,
            log_frames: false,
            contact: None,
        }
    }
}

impl std::fmt::Debug for WorldConfig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorldConfig")
            .field("seed", &self.seed)
            .field("topology", &self.topology)
            .field("contact", &self.contact.is_some())
            .finish_non_exhaustive()
    }
}

/// One frame seen on a bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoggedFrame {
    pub t_ns: u64,
    /// Index into [`World::bus_names`].
    pub bus: u8,
    pub frame: Frame,
}

struct SimBus {
    name: &'static str,
    /// A listener that sees every frame on the bus (the frame log), and through which bus faults set the state.
    logger: MemEndpoint,
    faults: Arc<BusFaultCell>,
    /// The arm whose faults act on this bus.
    arm: ArmName,
    state: BusState,
}

struct SimFollower {
    name: ArmName,
    firmware: FollowerFirmware,
    bus: MemEndpoint,
    faults: ArmFaults,
}

struct SimLeader {
    name: ArmName,
    firmware: LeaderFirmware,
    bus: MemEndpoint,
    faults: ArmFaults,
}

/// The simulated workcell.
pub struct World {
    clock: Arc<dyn Clock>,
    start: MonoTime,
    last: MonoTime,
    followers: Vec<SimFollower>,
    leaders: Vec<SimLeader>,
    buses: Vec<SimBus>,
    network: Arc<MemNetwork>,
    schedule: FaultSchedule,
    contact: Option<Box<dyn ContactModel>>,
    contact_events: [u64; 2],
    in_contact: [bool; 2],
    log: Option<Vec<LoggedFrame>>,
    stepped: bool,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World").field("start", &self.start).field("last", &self.last).finish_non_exhaustive()
    }
}

fn seed_for(seed: u64, bus: usize, side: u64) -> u64 {
    // SplitMix-style spreading so each hook has its own stream.
    let mut z = seed ^ ((bus as u64) << 8) ^ (side << 4) ^ 0x9E37_79B9_7F4A_7C15;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The endpoints of one simulated bus: the mock side (with fault hooks), hvla's side, the logger.
struct SimBusWiring {
    /// The arm's endpoint first, then `extra_mocks` more (a leader sharing the bus).
    mocks: Vec<MemEndpoint>,
    host: MemEndpoint,
    bus: SimBus,
}

impl SimBusWiring {
    fn new(arm: ArmName, bus_index: usize, extra_mocks: usize, clock: &Arc<dyn Clock>, cap: usize, seed: u64) -> Self {
        let cell = Arc::new(BusFaultCell::default());
        let mut eps = MemBus::endpoints(arm.as_str(), clock.clone(), 3 + extra_mocks, cap);
        let logger = eps.pop().expect("the logger endpoint");
        let mut host = eps.pop().expect("hvla's endpoint");
        // Frames the arm sends get the rx-direction faults; frames hvla sends the tx-direction ones.
        eps[0].set_hook(Some(Box::new(MockSideHook::new(cell.clone(), seed_for(seed, bus_index, 1)))));
        host.set_hook(Some(Box::new(HostSideHook::new(cell.clone(), seed_for(seed, bus_index, 2)))));
        let bus = SimBus { name: arm.as_str(), logger, faults: cell, arm, state: BusState::ErrorActive };
        SimBusWiring { mocks: eps, host, bus }
    }
}

impl World {
    /// Builds the world at the clock's current time; hvla's endpoints wait in [`World::network`].
    pub fn new(config: WorldConfig, clock: Arc<dyn Clock>, schedule: FaultSchedule) -> World {
        let start = clock.now();
        let network = MemNetwork::new();
        let mut followers = Vec::new();
        let mut leaders = Vec::new();
        let mut buses = Vec::new();
        let cap = config.ring_capacity;
        let leader_cfgs = [config.left_leader, config.right_leader];
        for (side, (follower_cfg, leader_cfg)) in [config.left, config.right].into_iter().zip(leader_cfgs).enumerate() {
            let (f_name, l_name) =
                if side == 0 { (ArmName::Left, ArmName::LeftLeader) } else { (ArmName::Right, ArmName::RightLeader) };
            // Follower bus: the mock follower (and, in firmware teleop, its leader), hvla, the logger.
            let shared = config.topology == Topology::SharedLeaderFollowerBus;
            let mut wiring =
                SimBusWiring::new(f_name, buses.len(), if shared { 1 } else { 0 }, &clock, cap, config.seed);
            network.offer(f_name.as_str(), wiring.host);
            followers.push(SimFollower {
                name: f_name,
                firmware: FollowerFirmware::new(follower_cfg, start),
                bus: wiring.mocks.remove(0),
                faults: ArmFaults::default(),
            });
            let shared_leader_ep = wiring.mocks.pop();
            buses.push(wiring.bus);
            if let Some(lc) = leader_cfg {
                let bus = match shared_leader_ep {
                    Some(ep) => ep,
                    None => {
                        let mut w = SimBusWiring::new(l_name, buses.len(), 0, &clock, cap, config.seed);
                        network.offer(l_name.as_str(), w.host);
                        buses.push(w.bus);
                        w.mocks.remove(0)
                    }
                };
                leaders.push(SimLeader {
                    name: l_name,
                    firmware: LeaderFirmware::new(lc, start),
                    bus,
                    faults: ArmFaults::default(),
                });
            }
        }
        World {
            clock,
            start,
            last: start,
            followers,
            leaders,
            buses,
            network,
            schedule,
            contact: config.contact,
            contact_events: [0; 2],
            in_contact: [false; 2],
            log: config.log_frames.then(Vec::new),
            stepped: false,
        }
    }

    /// Where hvla finds its endpoints (`mem:left`, ...).
    pub fn network(&self) -> &Arc<MemNetwork> {
        &self.network
    }

    /// The names of the buses, in the order of [`LoggedFrame::bus`].
    pub fn bus_names(&self) -> Vec<&'static str> {
        self.buses.iter().map(|b| b.name).collect()
    }

    /// Seconds since the world started.
    pub fn t_s(&self) -> f64 {
        self.last.secs_since(self.start)
    }

    /// Advances every arm to the clock's current time.
    pub fn step(&mut self) {
        let now = self.clock.now();
        let dt_s = now.secs_since(self.last).max(0.0);
        // Before the first step "the previous step" is before time zero, so faults at t = 0 fire.
        let prev_t_s = if self.stepped { self.last.secs_since(self.start) } else { -1.0 };
        self.stepped = true;
        let t_s = now.secs_since(self.start);
        self.last = now;

        // Bus faults first: they act on the frames of this step.
        for b in &mut self.buses {
            let f = self.schedule.bus_faults(b.arm, t_s);
            b.faults.set(&f);
            let state = if f.bus_off {
                BusState::BusOff
            } else if f.error_passive {
                BusState::ErrorPassive
            } else {
                BusState::ErrorActive
            };
            if state != b.state {
                b.state = state;
                b.logger.set_bus_state(state);
            }
        }

        for f in &mut self.followers {
            f.faults = self.schedule.arm_faults(f.name, t_s, prev_t_s);
            f.firmware.corrupt_limits = f.faults.corrupt_limits;
            while let Some(rx) = f.bus.try_recv() {
                f.firmware.handle(&rx.frame);
            }
            if let Some(offset) = f.faults.stale_target_offset_rad {
                let target = f.firmware.q_rad.map(|q| q + offset);
                f.firmware.set_stale_target(target);
            }
            if f.faults.estop_button {
                f.firmware.estop = true;
            }
            f.firmware.physics(dt_s, &f.faults);
        }

        if let Some(contact) = self.contact.as_mut() {
            let l = self.followers[0].firmware.physical_q_rad(&self.followers[0].faults);
            let r = self.followers[1].firmware.physical_q_rad(&self.followers[1].faults);
            let now_contact = contact.contacts(&l, &r);
            for i in 0..2 {
                if now_contact[i] && !self.in_contact[i] {
                    self.contact_events[i] += 1;
                }
                self.in_contact[i] = now_contact[i];
                self.followers[i].firmware.in_contact = now_contact[i];
            }
        }

        for f in &mut self.followers {
            f.firmware.emit(now, &f.faults, &mut f.bus);
        }
        for l in &mut self.leaders {
            l.faults = self.schedule.arm_faults(l.name, t_s, prev_t_s);
            // On a shared bus the leader's endpoint also sees its follower's feedback: only 0x191 concerns it.
            while let Some(rx) = l.bus.try_recv() {
                l.firmware.handle(&rx.frame, now);
            }
            if !l.faults.feedback_stop {
                l.firmware.emit(now, &l.faults, &mut l.bus);
            }
        }
        // In firmware teleop the follower executes its leader's frames (they arrive next step).

        if let Some(log) = self.log.as_mut() {
            for (i, b) in self.buses.iter_mut().enumerate() {
                while let Some(rx) = b.logger.try_recv() {
                    log.push(LoggedFrame { t_ns: rx.rx_time.as_nanos(), bus: i as u8, frame: rx.frame });
                }
            }
        } else {
            for b in &mut self.buses {
                while b.logger.try_recv().is_some() {}
            }
        }
    }

    /// The daemon-side faults active now (cameras, tick overruns, solver failures, panics).
    pub fn daemon_faults(&self) -> DaemonFaults {
        self.schedule.daemon_faults(self.t_s())
    }

    /// Contacts that began, per follower (left, right).
    pub fn contact_events(&self) -> [u64; 2] {
        self.contact_events
    }

    /// A follower's simulated firmware.
    pub fn follower(&self, arm: ArmName) -> Option<&FollowerFirmware> {
        self.followers.iter().find(|f| f.name == arm).map(|f| &f.firmware)
    }

    /// A follower's simulated firmware, to set up a test (a stale target, an initial pose).
    pub fn follower_mut(&mut self, arm: ArmName) -> Option<&mut FollowerFirmware> {
        self.followers.iter_mut().find(|f| f.name == arm).map(|f| &mut f.firmware)
    }

    /// A leader's simulated firmware.
    pub fn leader(&self, arm: ArmName) -> Option<&LeaderFirmware> {
        self.leaders.iter().find(|l| l.name == arm).map(|l| &l.firmware)
    }

    /// Every frame seen so far, if logging is on.
    pub fn frame_log(&self) -> Option<&[LoggedFrame]> {
        self.log.as_deref()
    }

    /// The frame log as bytes (t_ns, bus, id, len, data per frame), for byte-identity checks.
    pub fn frame_log_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        for f in self.log.as_deref().unwrap_or(&[]) {
            out.extend_from_slice(&f.t_ns.to_be_bytes());
            out.push(f.bus);
            out.extend_from_slice(&f.frame.id().to_be_bytes());
            out.push(f.frame.len() as u8);
            out.extend_from_slice(f.frame.data());
        }
        out
    }
}
