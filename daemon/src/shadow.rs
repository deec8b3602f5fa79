//! Shadow mode (`hvla run --shadow`): the real arms are only listened to, the loop drives a hil_mock twin seeded with their measured pose, so a new policy or config is watched before it moves anything.
//!
//! The real buses are opened and drained by a thread of their own that never sends a frame (no query, no enable,
//! no target): what the arms report — and how far they move on their own while the shadow runs — is kept for the
//! status line and the summary. The loop's buses are the twin's `mem:` buses; the twin starts at the real arms'
//! measured joints, so the commands it gets are the ones the real arms would have got.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread;
use std::time::{Duration, Instant};

use hvla_drivers::arm::FollowerFeedback;
use hvla_drivers::bus::{self, Bus};
use hvla_drivers::protocol::FirmwareProfile;
use hvla_drivers::time::Clock;
use hvla_hil_mock::firmware::PIPER_LIMITS_RAD;
use hvla_hil_mock::world::WorldConfig;

use crate::config::Config;

/// What the listener saw of the real arms.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RealArmsView {
    /// The joints at the start of the shadow run, rad.
    pub start_q_rad: [[f64; 6]; 2],
    /// The newest joints, rad (`None`: no joint feedback yet).
    pub q_rad: [Option<[f64; 6]>; 2],
    /// The largest |q − q_start| seen per arm, rad: the real arms should not move.
    pub max_motion_rad: [f64; 2],
    pub rx_frames: [u64; 2],
    /// Frames hvla sent on the real buses (must stay 0).
    pub tx_frames: [u64; 2],
}

/// The listener on the real buses.
pub struct Shadow {
    view: Arc<Mutex<RealArmsView>>,
    stop: Arc<AtomicBool>,
    thread: Option<thread::JoinHandle<()>>,
}

impl std::fmt::Debug for Shadow {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shadow").field("view", &self.view()).finish_non_exhaustive()
    }
}

impl Shadow {
    /// Opens the config's follower buses to listen, waits up to `wait` for both arms' joint feedback, and keeps
    /// listening on a thread of its own.
    pub fn start(config: &Config, clock: Arc<dyn Clock>, wait: Duration) -> Result<Shadow, String> {
        if config.in_process() {
            return Err("--shadow watches real arms: the config's buses are the in-process simulated ones (mem:); \
                        point buses.left/right at the robot (socketcan:… or socketcand://…)"
                .into());
        }
        let mut buses: Vec<Box<dyn Bus>> = Vec::new();
        for url in [&config.buses.left, &config.buses.right] {
            buses.push(bus::open(url, clock.clone(), None).map_err(|e| format!("shadow: {e}"))?);
        }
        let profile = config.buses.firmware.map_or(FirmwareProfile::SDK_DEFAULT, FirmwareProfile::for_version);
        let mut feedback = [FollowerFeedback::default(), FollowerFeedback::default()];
        let waited = Instant::now();
        while feedback.iter().any(|f| f.joint_state().is_none()) {
            if waited.elapsed() > wait {
                let arm = if feedback[0].joint_state().is_none() { "left" } else { "right" };
                return Err(format!(
                    "shadow: no joint feedback from the {arm} arm in {:.1} s; is it powered and on its bus? (hvla \
                     sends nothing in shadow mode, so the arm must be reporting already)",
                    wait.as_secs_f64()
                ));
            }
            drain(&mut buses, &mut feedback, &profile);
            thread::sleep(Duration::from_millis(2));
        }
        let start_q_rad = [0, 1].map(|i| feedback[i].joint_state().map_or([0.0; 6], |j| j.q_rad));
        let view = Arc::new(Mutex::new(RealArmsView { start_q_rad, ..RealArmsView::default() }));
        let stop = Arc::new(AtomicBool::new(false));
        let (v, s) = (view.clone(), stop.clone());
        let thread = thread::Builder::new()
            .name("hvla-shadow-listen".into())
            .spawn(move || {
                while !s.load(Ordering::Acquire) {
                    drain(&mut buses, &mut feedback, &profile);
                    if let Ok(mut view) = v.lock() {
                        for i in 0..2 {
                            let c = buses[i].counters();
                            view.rx_frames[i] = c.rx_frames;
                            view.tx_frames[i] = c.tx_frames;
                            if let Some(j) = feedback[i].joint_state() {
                                view.q_rad[i] = Some(j.q_rad);
                                let moved =
                                    (0..6).map(|k| (j.q_rad[k] - view.start_q_rad[i][k]).abs()).fold(0.0, f64::max);
                                view.max_motion_rad[i] = view.max_motion_rad[i].max(moved);
                            }
                        }
                    }
                    thread::sleep(Duration::from_millis(5));
                }
            })
            .map_err(|e| format!("cannot start the shadow listener: {e}"))?;
        Ok(Shadow { view, stop, thread: Some(thread) })
    }

    /// What the real arms did so far.
    pub fn view(&self) -> RealArmsView {
        self.view.lock().map(|v| *v).unwrap_or_default()
    }

    /// The twin: the config's simulated world with the followers at the real arms' measured joints (inside the
    /// mock's limits: an arm reported past them would refuse every target).
    pub fn twin_world(&self, config: &Config) -> Result<WorldConfig, String> {
        let mut world = config.mock.world_config()?;
        let start = self.view().start_q_rad;
        let clamp = |q: [f64; 6]| -> [f64; 6] {
            std::array::from_fn(|j| q[j].clamp(PIPER_LIMITS_RAD[j].0, PIPER_LIMITS_RAD[j].1))
        };
        world.left.initial_q_rad = clamp(start[0]);
        world.right.initial_q_rad = clamp(start[1]);
        Ok(world)
    }

    /// Stops listening; the last view.
    pub fn finish(mut self) -> RealArmsView {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.view()
    }
}

impl Drop for Shadow {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn drain(buses: &mut [Box<dyn Bus>], feedback: &mut [FollowerFeedback; 2], profile: &FirmwareProfile) {
    for (bus, fb) in buses.iter_mut().zip(feedback.iter_mut()) {
        while let Some(rx) = bus.try_recv() {
            let _ = fb.ingest(&rx, profile);
        }
    }
}
