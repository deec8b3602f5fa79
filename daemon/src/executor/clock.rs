//! The chunk clock τ (SPEC §5 "Chunk clock"): τ̇ = σ·speed_scale, σ's pause/resume ramps, the pause timer.
//!
//! Both σ and the effective speed move linearly toward their targets at 1/pause_ramp_s, so τ̇ is
//! piecewise quadratic in time and τ is integrated exactly (Simpson's rule is exact for quadratics),
//! never by summing rounded per-tick products. The same integral gives the look-ahead point: the
//! τ the clock will show T_la from now if the ramps go on as planned. That point only moves forward
//! and never passes the τ at which a pause will freeze the clock, so a pausing reference never runs
//! past its frozen value (the literal r(τ + τ̇·T_la) would, by up to ½·T_la²/pause_ramp_s of chunk time).

/// Times are ns, f64 (sub-ns τ under ramps), relative to the clock's epoch.
#[derive(Clone, Debug)]
pub(crate) struct ChunkClock {
    ramp_ns: f64,
    pause_after_ticks: u32,
    resume_after_ticks: u32,
    started: bool,
    epoch_ns: u64,
    /// The time of the last advance, ns (daemon clock).
    t_ns: u64,
    /// τ at `t_ns`, ns since the epoch.
    tau_ns: f64,
    sigma: f64,
    sigma_target: f64,
    speed: f64,
    speed_target: f64,
    /// Whether τ moves over the interval that starts at `t_ns`.
    advancing: bool,
    projected_run: u32,
    unprojected_run: u32,
    /// When σ reached 0 (daemon clock, ns), while it stays there.
    zero_since_ns: Option<u64>,
}

impl ChunkClock {
    pub(crate) fn new(pause_ramp_s: f64, pause_after_ticks: u32, resume_after_ticks: u32, speed_scale: f64) -> Self {
        ChunkClock {
            ramp_ns: pause_ramp_s * 1e9,
            pause_after_ticks,
            resume_after_ticks,
            started: false,
            epoch_ns: 0,
            t_ns: 0,
            tau_ns: 0.0,
            sigma: 1.0,
            sigma_target: 1.0,
            speed: speed_scale,
            speed_target: speed_scale,
            advancing: true,
            projected_run: 0,
            unprojected_run: 0,
            zero_since_ns: None,
        }
    }

    /// Starts the clock at `t_ns` with τ = t (first call only).
    pub(crate) fn start(&mut self, t_ns: u64) {
        if !self.started {
            self.started = true;
            self.epoch_ns = t_ns;
            self.t_ns = t_ns;
            self.tau_ns = 0.0;
        }
    }

    pub(crate) fn t_ns(&self) -> u64 {
        self.t_ns
    }

    /// τ at the last advance, ns since the epoch.
    pub(crate) fn tau_rel_ns(&self) -> f64 {
        self.tau_ns
    }

    /// A chunk-clock time since the epoch as the daemon's ns (rounded).
    pub(crate) fn to_abs_ns(&self, tau_rel_ns: f64) -> u64 {
        self.epoch_ns.saturating_add(tau_rel_ns.max(0.0).round() as u64)
    }

    /// An absolute chunk-clock time in ns as ns since the epoch.
    pub(crate) fn to_rel_ns(&self, tau_ns: u64) -> f64 {
        (i128::from(tau_ns) - i128::from(self.epoch_ns)) as f64
    }

    pub(crate) fn sigma(&self) -> f64 {
        self.sigma
    }

    /// The clock's rate now, τ̇ = σ·speed.
    pub(crate) fn rate(&self) -> f64 {
        self.sigma * self.speed
    }

    pub(crate) fn set_speed_target(&mut self, speed_scale: f64) {
        self.speed_target = speed_scale;
    }

    pub(crate) fn speed_target(&self) -> f64 {
        self.speed_target
    }

    /// Whether τ moves from now on (false during a protective stop inside a run).
    pub(crate) fn set_advancing(&mut self, advancing: bool) {
        self.advancing = advancing;
    }

    /// τ at `t_ns` ≥ the last advance, extrapolated along the planned ramps (ns since the epoch).
    pub(crate) fn tau_at(&self, t_ns: u64) -> f64 {
        if !self.advancing || t_ns <= self.t_ns {
            return self.tau_ns;
        }
        self.tau_ns + self.integral((t_ns - self.t_ns) as f64).0
    }

    /// Advances the clock to `t_ns` along the ramps planned at the last advance.
    pub(crate) fn advance_to(&mut self, t_ns: u64) {
        if t_ns <= self.t_ns {
            return;
        }
        let du = (t_ns - self.t_ns) as f64;
        if self.advancing {
            let sigma_before = self.sigma;
            let (dtau, _) = self.integral(du);
            self.tau_ns += dtau;
            self.sigma = self.sigma_at(du);
            self.speed = self.speed_at(du);
            if self.sigma > 0.0 {
                self.zero_since_ns = None;
            } else if self.zero_since_ns.is_none() {
                // The exact time σ reached 0 inside the interval (the ramp is linear).
                let reached_after_ns = (sigma_before * self.ramp_ns).min(du);
                self.zero_since_ns = Some(self.t_ns + reached_after_ns.round() as u64);
            }
        }
        self.t_ns = t_ns;
    }

    /// One tick's projection flag (the previous command was projected): counts consecutive runs and
    /// sets where σ ramps next. Only called while the reference is being followed.
    pub(crate) fn observe_projection(&mut self, projected: bool) {
        if projected {
            self.projected_run = self.projected_run.saturating_add(1);
            self.unprojected_run = 0;
        } else {
            self.unprojected_run = self.unprojected_run.saturating_add(1);
            self.projected_run = 0;
        }
        if self.projected_run >= self.pause_after_ticks {
            self.sigma_target = 0.0;
        } else if self.unprojected_run >= self.resume_after_ticks {
            self.sigma_target = 1.0;
        }
        if self.sigma_target > 0.0 {
            // Resuming: the time at σ = 0 ends now, not when σ has grown measurably.
            self.zero_since_ns = None;
        }
    }

    /// How long σ has been 0 at `t_ns`, ns.
    pub(crate) fn paused_for_ns(&self, t_ns: u64) -> Option<u64> {
        self.zero_since_ns.map(|since| t_ns.saturating_sub(since))
    }

    /// σ back to 1 at once, counters cleared (a fresh start: new run, dropped chunk).
    pub(crate) fn reset_sigma(&mut self) {
        self.sigma = 1.0;
        self.sigma_target = 1.0;
        self.projected_run = 0;
        self.unprojected_run = 0;
        self.zero_since_ns = None;
    }

    /// The look-ahead point: τ after `lookahead_ns` more along the planned ramps (ns since the epoch),
    /// and the clock's rate there, which is that point's own rate of motion (d/dt of τ(t + T_la)).
    pub(crate) fn lookahead(&self, lookahead_ns: f64) -> (f64, f64) {
        if !self.advancing {
            return (self.tau_ns, 0.0);
        }
        let (dtau, rate_end) = self.integral(lookahead_ns);
        (self.tau_ns + dtau, rate_end)
    }

    fn sigma_at(&self, du: f64) -> f64 {
        ramp(self.sigma, self.sigma_target, du / self.ramp_ns)
    }

    fn speed_at(&self, du: f64) -> f64 {
        ramp(self.speed, self.speed_target, du / self.ramp_ns)
    }

    fn rate_at(&self, du: f64) -> f64 {
        self.sigma_at(du) * self.speed_at(du)
    }

    /// ∫₀^du τ̇ dt (ns of τ) and τ̇ at du. τ̇ is the product of two clamped linear ramps: a quadratic
    /// between the (at most two) instants where a ramp reaches its target, so Simpson per piece is exact.
    fn integral(&self, du: f64) -> (f64, f64) {
        if du <= 0.0 {
            return (0.0, self.rate());
        }
        let sigma_steady = self.sigma == self.sigma_target;
        let speed_steady = self.speed == self.speed_target;
        if sigma_steady && speed_steady {
            // The usual case, exact in f64 for τ̇ = 1.
            let k = self.rate();
            return (k * du, k);
        }
        let mut cuts = [du; 2];
        if !sigma_steady {
            cuts[0] = ((self.sigma_target - self.sigma).abs() * self.ramp_ns).min(du);
        }
        if !speed_steady {
            cuts[1] = ((self.speed_target - self.speed).abs() * self.ramp_ns).min(du);
        }
        if cuts[0] > cuts[1] {
            cuts.swap(0, 1);
        }
        let mut total = 0.0;
        let mut a = 0.0;
        for b in [cuts[0], cuts[1], du] {
            if b > a {
                let mid = 0.5 * (a + b);
                total += (b - a) / 6.0 * (self.rate_at(a) + 4.0 * self.rate_at(mid) + self.rate_at(b));
                a = b;
            }
        }
        (total, self.rate_at(du))
    }
}

/// `from` moved toward `to` by `amount` (both in [0, 1] units per ramp), stopping at `to`; lands
/// exactly on `to` once within 1e-12 so that "σ = 0" is a clean state.
fn ramp(from: f64, to: f64, amount: f64) -> f64 {
    let v = if to > from { (from + amount).min(to) } else { (from - amount).max(to) };
    if (v - to).abs() < 1e-12 { to } else { v }
}
