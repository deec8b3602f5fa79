//! Key-action labels (SPEC section 3, the paper's appendix): the frame after each gripper transition and the episode's last frame, per arm, per episode.
//!
//! Over one episode of N frames (0-based) with binary gripper states g:
//! `I = {k+1 : |g_{k+1} − g_k| > 0.5, 0 ≤ k < N−1} ∪ {N−1}`; the label at k is `u_τ(k)` with
//! `τ(k) = min{j ∈ I : j ≥ k}`. Left and right are labelled independently (their labels may point
//! at different frames), and a label never reaches across an episode boundary:
//! [`label_episodes`] splits the frames at every change of episode index first.

use core::fmt;

use crate::{ACTION_DIM, ARM_DIM, Arm, DualVector, GRIPPER_INDICES};

/// Data that cannot be labelled.
#[derive(Clone, Debug, PartialEq)]
pub enum LabelError {
    /// A gripper value is NaN or infinite.
    NonFiniteGripper { arm: Arm, frame: usize, value: f64 },
    /// The episode index column and the state column differ in length.
    LengthMismatch { states: usize, episode_index: usize },
    /// An episode's frames are not contiguous (the index returns after another episode).
    EpisodeNotContiguous { episode: u64, frame: usize },
}

impl fmt::Display for LabelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LabelError::NonFiniteGripper { arm, frame, value } => write!(
                f,
                "{arm} gripper at frame {frame} is {value}: the commanded gripper state is unknown there; \
                 re-record or repair that frame"
            ),
            LabelError::LengthMismatch { states, episode_index } => write!(
                f,
                "{states} states but {episode_index} episode indices; the columns must have one entry per frame"
            ),
            LabelError::EpisodeNotContiguous { episode, frame } => write!(
                f,
                "episode {episode} continues at frame {frame} after another episode; sort the frames by \
                 episode and frame index first"
            ),
        }
    }
}

impl std::error::Error for LabelError {}

/// The key-action indices `I` of one arm's gripper sequence (ascending; empty for an empty episode).
pub fn key_action_indices(gripper: &[f64]) -> Vec<usize> {
    let n = gripper.len();
    if n == 0 {
        return Vec::new();
    }
    let mut out: Vec<usize> =
        (0..n - 1).filter(|&k| (gripper[k + 1] - gripper[k]).abs() > 0.5).map(|k| k + 1).collect();
    // N−1 is always a key-action; it may already be there (a transition into the last frame).
    if out.last() != Some(&(n - 1)) {
        out.push(n - 1);
    }
    out
}

/// `τ(k)` for every frame k of one arm: the first key-action index at or after k.
pub fn key_action_targets(gripper: &[f64]) -> Vec<usize> {
    let indices = key_action_indices(gripper);
    let mut out = Vec::with_capacity(gripper.len());
    let mut next = 0;
    for k in 0..gripper.len() {
        while indices[next] < k {
            next += 1; // never runs past the end: the last index is N−1 ≥ k.
        }
        out.push(indices[next]);
    }
    out
}

/// One episode's labels.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeLabels {
    /// `τ(k)` per frame, `[left, right]` (frame indices within the episode).
    pub tau: [Vec<usize>; 2],
    /// The 14-D key-action label per frame: `[u^L_τL(k), u^R_τR(k)]`.
    pub labels: Vec<DualVector>,
}

/// Labels one episode of camera-frame states `u` (grippers at indices 6 and 13, binary).
pub fn label_episode(states: &[DualVector]) -> Result<EpisodeLabels, LabelError> {
    let mut tau: [Vec<usize>; 2] = [Vec::new(), Vec::new()];
    for arm in Arm::BOTH {
        let gi = GRIPPER_INDICES[arm.index()];
        let g: Vec<f64> = states.iter().map(|s| s[gi]).collect();
        if let Some((frame, &value)) = g.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(LabelError::NonFiniteGripper { arm, frame, value });
        }
        tau[arm.index()] = key_action_targets(&g);
    }
    let labels = (0..states.len())
        .map(|k| {
            let mut label = [0.0; ACTION_DIM];
            for arm in Arm::BOTH {
                let start = arm.index() * ARM_DIM;
                let source = &states[tau[arm.index()][k]];
                label[start..start + ARM_DIM].copy_from_slice(&source[start..start + ARM_DIM]);
            }
            label
        })
        .collect();
    Ok(EpisodeLabels { tau, labels })
}

/// Labels a whole column of frames that carries an episode index per frame (LeRobot's
/// `episode_index`). Each episode is labelled on its own; the result has one label per frame,
/// in the input order.
pub fn label_episodes(states: &[DualVector], episode_index: &[u64]) -> Result<Vec<DualVector>, LabelError> {
    if states.len() != episode_index.len() {
        return Err(LabelError::LengthMismatch { states: states.len(), episode_index: episode_index.len() });
    }
    let mut out = Vec::with_capacity(states.len());
    let mut finished = std::collections::BTreeSet::new();
    let mut start = 0;
    while start < states.len() {
        let episode = episode_index[start];
        if !finished.insert(episode) {
            return Err(LabelError::EpisodeNotContiguous { episode, frame: start });
        }
        let mut end = start + 1;
        while end < states.len() && episode_index[end] == episode {
            end += 1;
        }
        out.extend(label_episode(&states[start..end])?.labels);
        start = end;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_follow_the_rule() {
        assert_eq!(key_action_indices(&[]), Vec::<usize>::new());
        assert_eq!(key_action_indices(&[1.0]), vec![0]);
        assert_eq!(key_action_indices(&[1.0, 1.0, 0.0, 0.0, 1.0, 1.0]), vec![2, 4, 5]);
        // A transition into the last frame is listed once.
        assert_eq!(key_action_indices(&[1.0, 1.0, 0.0]), vec![2]);
        assert_eq!(key_action_targets(&[1.0, 1.0, 0.0, 0.0, 1.0, 1.0]), vec![2, 2, 2, 4, 4, 5]);
    }
}
