//! The executor's fixed-size history of sent commands: for "did the commanded joints move over [t_obs, now]",
//! "has the arm come to rest", and the chunk-clock time τ at a past instant (t_obs).

use super::TWO_ARM_JOINTS;

#[derive(Clone, Copy, Debug)]
struct Entry {
    t_ns: u64,
    /// τ when the command was sent, ns since the chunk clock's epoch.
    tau_ns: f64,
    q_rad: [f64; TWO_ARM_JOINTS],
}

/// A ring of the last `capacity` ticks' sent commands, allocated once.
#[derive(Clone, Debug)]
pub(crate) struct CommandHistory {
    entries: Box<[Entry]>,
    /// Index of the newest entry.
    newest: usize,
    len: usize,
}

/// How far the commanded joints moved over a window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Excursion {
    /// ∞-norm over joints of each joint's peak-to-peak range, rad.
    pub(crate) range_rad: f64,
    /// Whether the history reaches back to the window's start (else the range covers only part of it).
    pub(crate) covered: bool,
}

impl CommandHistory {
    /// Start-up only: allocates `capacity` (≥ 2) entries.
    pub(crate) fn new(capacity: usize) -> Self {
        let empty = Entry { t_ns: 0, tau_ns: 0.0, q_rad: [0.0; TWO_ARM_JOINTS] };
        CommandHistory { entries: vec![empty; capacity.max(2)].into_boxed_slice(), newest: 0, len: 0 }
    }

    /// Records a sent command. A time not after the newest entry replaces that entry (same tick).
    pub(crate) fn push(&mut self, t_ns: u64, tau_ns: f64, q_rad: &[f64; TWO_ARM_JOINTS]) {
        let entry = Entry { t_ns, tau_ns, q_rad: *q_rad };
        if self.len > 0 && t_ns <= self.entries[self.newest].t_ns {
            self.entries[self.newest] = Entry { t_ns: self.entries[self.newest].t_ns, ..entry };
            return;
        }
        self.newest = (self.newest + 1) % self.entries.len();
        self.entries[self.newest] = entry;
        self.len = (self.len + 1).min(self.entries.len());
    }

    /// The last sent command.
    pub(crate) fn last_q(&self) -> Option<&[f64; TWO_ARM_JOINTS]> {
        (self.len > 0).then(|| &self.entries[self.newest].q_rad)
    }

    /// The time and τ of the newest entry.
    pub(crate) fn newest_point(&self) -> Option<(u64, f64)> {
        (self.len > 0).then(|| (self.entries[self.newest].t_ns, self.entries[self.newest].tau_ns))
    }

    /// The time of the oldest entry.
    pub(crate) fn oldest_t_ns(&self) -> Option<u64> {
        (self.len > 0).then(|| self.at(self.len - 1).t_ns)
    }

    /// Entry `age` ticks back (0 = newest); `age < len`.
    fn at(&self, age: usize) -> &Entry {
        let n = self.entries.len();
        &self.entries[(self.newest + n - age) % n]
    }

    /// τ at a past instant `t_ns`, interpolated linearly between the surrounding entries; `None` when
    /// `t_ns` is before the oldest entry. At or after the newest entry: that entry's τ (the caller
    /// extrapolates from the clock instead).
    pub(crate) fn tau_at(&self, t_ns: u64) -> Option<f64> {
        if self.len == 0 {
            return None;
        }
        let mut later = self.at(0);
        if t_ns >= later.t_ns {
            return Some(later.tau_ns);
        }
        for age in 1..self.len {
            let e = self.at(age);
            if e.t_ns <= t_ns {
                let f = (t_ns - e.t_ns) as f64 / (later.t_ns - e.t_ns) as f64;
                return Some(e.tau_ns + f * (later.tau_ns - e.tau_ns));
            }
            later = e;
        }
        None
    }

    /// How far the commanded joints moved from `t_from_ns` to the newest entry: the entries after
    /// `t_from_ns` and the one in force at `t_from_ns` (the newest at or before it).
    pub(crate) fn excursion_since(&self, t_from_ns: u64) -> Excursion {
        let mut lo = [f64::INFINITY; TWO_ARM_JOINTS];
        let mut hi = [f64::NEG_INFINITY; TWO_ARM_JOINTS];
        let mut covered = false;
        for age in 0..self.len {
            let e = self.at(age);
            for j in 0..TWO_ARM_JOINTS {
                lo[j] = lo[j].min(e.q_rad[j]);
                hi[j] = hi[j].max(e.q_rad[j]);
            }
            if e.t_ns <= t_from_ns {
                covered = true;
                break;
            }
        }
        let mut range_rad: f64 = 0.0;
        if self.len > 0 {
            for j in 0..TWO_ARM_JOINTS {
                range_rad = range_rad.max(hi[j] - lo[j]);
            }
        }
        Excursion { range_rad, covered }
    }
}
