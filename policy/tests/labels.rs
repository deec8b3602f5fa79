//! Key-action labels on constructed episodes: left and right point at different frames, and no label crosses an episode boundary.

use hvla_policy::DualVector;
use hvla_policy::labels::{LabelError, key_action_indices, label_episode, label_episodes};
use proptest::prelude::*;

/// Frame k's state: left x = k, right x = 100 + k (so a label names its source frame), given grippers.
fn episode(left_g: &[f64], right_g: &[f64], offset: f64) -> Vec<DualVector> {
    left_g
        .iter()
        .zip(right_g)
        .enumerate()
        .map(|(k, (&gl, &gr))| {
            let mut u = [0.0; 14];
            u[0] = offset + k as f64;
            u[6] = gl;
            u[7] = offset + 100.0 + k as f64;
            u[13] = gr;
            u
        })
        .collect()
}

fn source_frames(labels: &[DualVector], offset: f64) -> Vec<(usize, usize)> {
    labels.iter().map(|l| ((l[0] - offset) as usize, (l[7] - offset - 100.0) as usize)).collect()
}

#[test]
fn dual_arm_labels_point_at_different_frames() {
    // Left closes at frame 3; right closes at 6 and reopens at 8. N = 10.
    let left = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let right = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0];
    assert_eq!(key_action_indices(&left), vec![3, 9]);
    assert_eq!(key_action_indices(&right), vec![6, 8, 9]);
    let states = episode(&left, &right, 0.0);
    let labels = label_episode(&states).expect("finite grippers");
    assert_eq!(labels.tau[0], vec![3, 3, 3, 3, 9, 9, 9, 9, 9, 9]);
    assert_eq!(labels.tau[1], vec![6, 6, 6, 6, 6, 6, 6, 8, 8, 9]);
    let frames = source_frames(&labels.labels, 0.0);
    assert_eq!(frames[0], (3, 6));
    assert_eq!(frames[4], (9, 6));
    assert_eq!(frames[7], (9, 8));
    assert_eq!(frames[9], (9, 9));
    // The label carries the whole u of its frame, gripper included (the state after the transition).
    assert_eq!(labels.labels[0][6], 0.0);
    assert_eq!(labels.labels[0][13], 0.0);
    assert_eq!(labels.labels[7][13], 1.0);
}

#[test]
fn labels_never_cross_an_episode_boundary() {
    // Episode 7: no transition at all → every label is its own last frame (4), even though the
    // next episode closes its grippers at its frame 2.
    let a = episode(&[1.0; 5], &[1.0; 5], 0.0);
    let b = episode(&[1.0, 1.0, 0.0, 0.0, 0.0], &[1.0, 0.0, 0.0, 0.0, 1.0], 1000.0);
    let states: Vec<DualVector> = a.iter().chain(b.iter()).copied().collect();
    let index = [7, 7, 7, 7, 7, 3, 3, 3, 3, 3];
    let labels = label_episodes(&states, &index).expect("contiguous episodes");
    assert_eq!(labels.len(), 10);
    assert_eq!(source_frames(&labels[..5], 0.0), vec![(4, 4); 5]);
    assert_eq!(source_frames(&labels[5..], 1000.0), vec![(2, 1), (2, 1), (2, 4), (4, 4), (4, 4)]);
}

#[test]
fn bad_columns_are_named() {
    let s = episode(&[1.0; 3], &[1.0; 3], 0.0);
    assert_eq!(label_episodes(&s, &[0, 0]), Err(LabelError::LengthMismatch { states: 3, episode_index: 2 }));
    let s = episode(&[1.0; 4], &[1.0; 4], 0.0);
    assert_eq!(label_episodes(&s, &[0, 1, 0, 0]), Err(LabelError::EpisodeNotContiguous { episode: 0, frame: 2 }));
    let mut s = episode(&[1.0; 3], &[1.0; 3], 0.0);
    s[1][13] = f64::NAN;
    let err = label_episode(&s).unwrap_err();
    assert!(err.to_string().contains("right gripper at frame 1"), "{err}");
    assert!(label_episodes(&[], &[]).expect("empty is fine").is_empty());
}

proptest! {
    /// For any binary gripper sequence: τ(k) ≥ k, τ(k) is a key index, no key index lies in
    /// [k, τ(k)), and the last frame is always a key index.
    #[test]
    fn tau_is_the_next_key_index(g in prop::collection::vec(prop::bool::ANY, 1..60)) {
        let g: Vec<f64> = g.into_iter().map(|b| if b { 1.0 } else { 0.0 }).collect();
        let idx = key_action_indices(&g);
        prop_assert_eq!(idx.last().copied(), Some(g.len() - 1));
        for &i in &idx[..idx.len() - 1] {
            prop_assert!(i >= 1 && (g[i] - g[i - 1]).abs() > 0.5);
        }
        let tau = hvla_policy::labels::key_action_targets(&g);
        for (k, &t) in tau.iter().enumerate() {
            prop_assert!(t >= k && idx.contains(&t));
            prop_assert!(!idx.iter().any(|&i| i >= k && i < t));
        }
    }
}
