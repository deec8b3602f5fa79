//! The per-class influence distance d_infl, its start-up check (`hvla check` prints it), and the distance check at
//! the *measured* configuration (SPEC §5).
//!
//! `CollisionScene::new` derives the same d_infl internally; [`check_influence`] recomputes it from the config
//! and refuses a scene that disagrees, so the two derivations can never drift apart unnoticed.

use std::fmt;

use crate::collision::{Candidate, ClassParams, CollisionConfig, CollisionScene, PairClass, PairClassConfig, PairId};

/// d_infl = d_safe + v_pair²/(2·a_sep) + v_pair·t_react: a pair gets a row closer than this. At d_infl the
/// approach bound √(2·a_sep·(d − d_safe)) is already ≥ v_pair, so a pair entering the zone meets a bound equal
/// to v_pair, never a step (the t_react term leaves one reaction time of travel at v_pair before braking).
pub fn influence_distance_m(d_safe_m: f64, a_sep_m_s2: f64, v_pair_m_s: f64, t_react_s: f64) -> f64 {
    d_safe_m + v_pair_m_s * v_pair_m_s / (2.0 * a_sep_m_s2) + v_pair_m_s * t_react_s
}

/// v_pair of a class: the TCP cap for arm–environment pairs, twice it for arm–arm (both ends may move), m/s.
pub fn pair_speed_m_s(class: PairClass, tcp_speed_cap_m_s: f64) -> f64 {
    match class {
        PairClass::ArmArm => 2.0 * tcp_speed_cap_m_s,
        _ => tcp_speed_cap_m_s,
    }
}

fn class_config(config: &CollisionConfig, class: PairClass) -> &PairClassConfig {
    match class {
        PairClass::ArmArm => &config.arm_arm,
        PairClass::LinkTable => &config.link_table,
        PairClass::FingerTable => &config.finger_table,
        PairClass::Workspace => &config.workspace,
        PairClass::Obstacle => &config.obstacle,
    }
}

/// Every class's parameters derived from `[collision]`, indexed by [`PairClass::index`].
pub fn derive_class_params(config: &CollisionConfig) -> [ClassParams; 5] {
    PairClass::ALL.map(|class| {
        let c = class_config(config, class);
        let v = pair_speed_m_s(class, config.tcp_speed_cap_m_s);
        ClassParams {
            d_safe_m: c.d_safe_m,
            a_sep_m_s2: c.a_sep_m_s2,
            v_pair_m_s: v,
            d_infl_m: influence_distance_m(c.d_safe_m, c.a_sep_m_s2, v, config.t_react_s),
        }
    })
}

/// One class's line in `hvla check`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClassInfluence {
    /// The class.
    pub class: PairClass,
    /// Its derived parameters (d_safe, a_sep, v_pair, d_infl).
    pub params: ClassParams,
    /// The approach bound a pair meets when it enters the zone (at d_infl), m/s; equals v_pair when the check
    /// passes.
    pub bound_at_entry_m_s: f64,
}

/// Why the influence distances are unusable, with what to change.
#[derive(Clone, Debug, PartialEq)]
pub enum InfluenceError {
    /// The scene was built with other class parameters than this config derives.
    SceneMismatch {
        /// The class.
        class: PairClass,
        /// The scene's d_infl, m.
        scene_d_infl_m: f64,
        /// This config's, m.
        derived_d_infl_m: f64,
    },
    /// At d_infl the bound is below v_pair: entering the zone would step the bound.
    BoundStepsAtEntry {
        /// The class.
        class: PairClass,
        /// The bound at d_infl, m/s.
        bound_at_entry_m_s: f64,
        /// v_pair, m/s.
        v_pair_m_s: f64,
    },
    /// The tick period is not a positive time.
    BadTickPeriod {
        /// The value given, s.
        dt_s: f64,
    },
}

impl fmt::Display for InfluenceError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SceneMismatch { class, scene_d_infl_m, derived_d_infl_m } => write!(
                f,
                "collision class {}: the scene's d_infl is {scene_d_infl_m} m but [collision] gives \
                 {derived_d_infl_m} m; rebuild the collision scene from the config in use",
                class.config_name()
            ),
            Self::BoundStepsAtEntry { class, bound_at_entry_m_s, v_pair_m_s } => write!(
                f,
                "collision class {}: a pair entering the influence zone meets a bound of {bound_at_entry_m_s} m/s, \
                 below v_pair = {v_pair_m_s} m/s, so the bound would step; raise collision.t_react_s or lower \
                 collision.{}.a_sep_m_s2",
                class.config_name(),
                class.config_name()
            ),
            Self::BadTickPeriod { dt_s } => write!(f, "tick period {dt_s} s: it must be a positive time"),
        }
    }
}

impl std::error::Error for InfluenceError {}

/// Checks every class: the scene's d_infl equals the one derived from `config` (within 1e-12 m), and the bound
/// at d_infl, with the tick period `dt_s` (the x/(2·dt) term), is v_pair, so entering a zone never steps it.
pub fn check_influence(
    scene: &CollisionScene,
    config: &CollisionConfig,
    dt_s: f64,
) -> Result<[ClassInfluence; 5], InfluenceError> {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return Err(InfluenceError::BadTickPeriod { dt_s });
    }
    let derived = derive_class_params(config);
    let mut out =
        [ClassInfluence { class: PairClass::ArmArm, params: ClassParams::default(), bound_at_entry_m_s: 0.0 }; 5];
    for class in PairClass::ALL {
        let params = derived[class.index()];
        let scene_d_infl_m = scene.class_params(class).d_infl_m;
        if (scene_d_infl_m - params.d_infl_m).abs() > 1e-12 {
            return Err(InfluenceError::SceneMismatch { class, scene_d_infl_m, derived_d_infl_m: params.d_infl_m });
        }
        let bound_at_entry_m_s = params.approach_bound_m_s(params.d_infl_m, dt_s);
        // Relative slack for the rounding of v²/(2a) through the square root.
        if bound_at_entry_m_s < params.v_pair_m_s * (1.0 - 1e-12) {
            return Err(InfluenceError::BoundStepsAtEntry { class, bound_at_entry_m_s, v_pair_m_s: params.v_pair_m_s });
        }
        out[class.index()] = ClassInfluence { class, params, bound_at_entry_m_s };
    }
    Ok(out)
}

/// A pair measured closer than half its class's d_safe: protective stop (a transient cause, SPEC §5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeasuredDistanceViolation {
    /// Index in the scene's pair table.
    pub pair_index: u16,
    /// Which pair.
    pub pair: PairId,
    /// Its class.
    pub class: PairClass,
    /// The distance at the measured configuration, m.
    pub distance_m: f64,
    /// d_safe/2 of the class, m.
    pub limit_m: f64,
}

impl fmt::Display for MeasuredDistanceViolation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "measured distance of pair {:?} ({}) is {:.4} m, below d_safe/2 = {:.4} m: protective stop; the arms are \
             closer than commanded (check tracking, the zero variant and the collision geometry)",
            self.pair,
            self.class.config_name(),
            self.distance_m,
            self.limit_m
        )
    }
}

impl std::error::Error for MeasuredDistanceViolation {}

/// The distance check at the measured configuration: `candidates` must come from a query at the *measured*
/// joints. Returns the worst pair (smallest d − d_safe/2) if any is below d_safe/2. No allocation.
///
/// A class with d_safe = 0 (the workspace box) trips when d < 0, i.e. when a body is measured outside the box.
pub fn check_measured_distances(candidates: &[Candidate]) -> Result<(), MeasuredDistanceViolation> {
    let mut worst: Option<(f64, &Candidate)> = None;
    for c in candidates {
        let limit = 0.5 * c.params.d_safe_m;
        // A NaN distance is treated as a violation: a measurement that cannot be evaluated is not clear.
        let excess = if c.distance_m.is_nan() { f64::NEG_INFINITY } else { c.distance_m - limit };
        if excess < 0.0 && worst.is_none_or(|(w, _)| excess < w) {
            worst = Some((excess, c));
        }
    }
    match worst {
        None => Ok(()),
        Some((_, c)) => Err(MeasuredDistanceViolation {
            pair_index: c.pair_index,
            pair: c.pair,
            class: c.class,
            distance_m: c.distance_m,
            limit_m: 0.5 * c.params.d_safe_m,
        }),
    }
}
