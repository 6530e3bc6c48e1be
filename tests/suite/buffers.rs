//! Replay, episode and sequence buffers against hand-computed expectations.

use cinder::buffer::{
    EpisodeBuffer, EpisodeStep, ReplayBuffer, SequenceBuffer, Transition, discounted_return, gae,
    reward_to_go,
};
use cinder::env::{Action, Space};

fn push(buffer: &mut ReplayBuffer, i: usize, terminated: bool) {
    let obs = [i as f32, -(i as f32)];
    let next = [i as f32 + 0.5, 0.0];
    buffer.push(Transition {
        observation: &obs,
        action: &[(i % 3) as f32],
        reward: i as f32 * 10.0,
        next_observation: &next,
        terminated,
        truncated: !terminated && i % 5 == 4,
    });
}

#[test]
fn replay_ring_overwrites_the_oldest() {
    let mut buffer = ReplayBuffer::new(4, 2, 1, 0);
    for i in 0..6 {
        push(&mut buffer, i, i == 2);
    }
    assert_eq!(buffer.len(), 4);
    // Slots 0 and 1 now hold transitions 4 and 5; slots 2 and 3 still 2 and 3.
    let stored: Vec<f32> = (0..4).map(|s| buffer.get(s).observation[0]).collect();
    assert_eq!(stored, vec![4.0, 5.0, 2.0, 3.0]);
    assert!(buffer.get(2).terminated);
    assert!(buffer.get(0).truncated && !buffer.get(0).terminated);
}

#[test]
fn replay_batches_gather_whole_rows() {
    let mut buffer = ReplayBuffer::new(10, 2, 1, 0);
    for i in 0..10 {
        push(&mut buffer, i, i % 4 == 1);
    }
    let batch = buffer.gather(&[3, 1, 3]);
    assert_eq!(batch.size, 3);
    assert_eq!(batch.observations, vec![3.0, -3.0, 1.0, -1.0, 3.0, -3.0]);
    assert_eq!(batch.next_observations, vec![3.5, 0.0, 1.5, 0.0, 3.5, 0.0]);
    assert_eq!(batch.actions, vec![0.0, 1.0, 0.0]);
    assert_eq!(batch.rewards, vec![30.0, 10.0, 30.0]);
    assert_eq!(batch.terminated, vec![0.0, 1.0, 0.0]);
}

#[test]
fn replay_sampling_is_seeded_and_uniform() {
    let fill = |seed| {
        let mut b = ReplayBuffer::new(100, 2, 1, seed);
        for i in 0..50 {
            push(&mut b, i, false);
        }
        b
    };
    let (mut a, mut b, mut c) = (fill(1), fill(1), fill(2));
    let ia = a.sample_indices(64);
    assert_eq!(ia, b.sample_indices(64));
    assert_ne!(ia, c.sample_indices(64));
    assert!(ia.iter().all(|&i| i < 50), "only filled slots are sampled");
    let mut counts = [0usize; 50];
    for i in a.sample_indices(50_000) {
        counts[i] += 1;
    }
    // Each slot expects 1000 draws; 5 sigma is about 160.
    assert!(
        counts.iter().all(|&c| (840..=1160).contains(&c)),
        "{counts:?}"
    );
}

#[test]
fn discounted_return_and_reward_to_go() {
    let r = [1.0, 2.0, 3.0];
    assert!((discounted_return(&r, 0.5) - (1.0 + 0.5 * 2.0 + 0.25 * 3.0)).abs() < 1e-12);
    // Terminated: nothing after the last step.
    let g = reward_to_go(&r, 0.5, 0.0);
    assert_eq!(g, vec![2.75, 3.5, 3.0]);
    // Truncated: the final state's value 4 is bootstrapped, discounted by γ^(T−k).
    let g = reward_to_go(&r, 0.5, 4.0);
    assert_eq!(
        g,
        vec![2.75 + 0.125 * 4.0, 3.5 + 0.25 * 4.0, 3.0 + 0.5 * 4.0]
    );
}

#[test]
fn gae_matches_hand_computation() {
    let (r, v) = ([1.0, 0.0, 2.0], [0.5, 1.0, 1.5]);
    let (gamma, lambda) = (0.9, 0.8);
    // Truncated with V(s_T) = 2: δ_2 = 2 + 0.9·2 − 1.5 = 2.3, δ_1 = 0 + 0.9·1.5 − 1 = 0.35,
    // δ_0 = 1 + 0.9·1 − 0.5 = 1.4; A_2 = 2.3, A_1 = 0.35 + 0.72·2.3, A_0 = 1.4 + 0.72·A_1.
    let a = gae(&r, &v, 2.0, gamma, lambda);
    let a1 = 0.35 + 0.72 * 2.3;
    let expected = [1.4 + 0.72 * a1, a1, 2.3];
    for (x, y) in a.iter().zip(expected) {
        assert!((x - y).abs() < 1e-12, "{a:?}");
    }
    // Terminated: V(s_T) = 0 changes only δ_2 = 2 − 1.5 = 0.5.
    let a = gae(&r, &v, 0.0, gamma, lambda);
    assert!((a[2] - 0.5).abs() < 1e-12);
    // λ = 1 is reward-to-go minus the baseline.
    let a = gae(&r, &v, 2.0, gamma, 1.0);
    let g = reward_to_go(&r, gamma, 2.0);
    for k in 0..3 {
        assert!((a[k] - (g[k] - v[k])).abs() < 1e-12);
    }
}

#[test]
fn episode_buffer_keeps_episodes_apart() {
    let mut buffer = EpisodeBuffer::new();
    let step = |r: f64| EpisodeStep {
        observation: vec![0.0],
        action: vec![0.0],
        reward: r,
        behaviour_log_prob: None,
    };
    buffer.push(step(1.0));
    buffer.push(step(2.0));
    buffer.end_episode(true, vec![9.0]);
    buffer.push(step(5.0));
    buffer.end_episode(false, vec![7.0]);
    buffer.push(step(100.0)); // running, not yet finished
    assert_eq!(buffer.total_steps(), 3);
    let episodes = buffer.drain();
    assert_eq!(episodes.len(), 2);
    assert_eq!(episodes[0].rewards(), vec![1.0, 2.0]);
    assert!(episodes[0].terminated && !episodes[1].terminated);
    assert_eq!(episodes[1].final_observation, vec![7.0]);
    assert_eq!(episodes[1].total_reward(), 5.0);
    assert!(buffer.episodes().is_empty());
}

/// Two episodes of scalar observations t·10 + k (episode t, step k), discrete actions.
fn sequence_buffer(capacity: usize) -> SequenceBuffer {
    let obs_space = Space::symmetric(&[1000.0]);
    let mut buffer = SequenceBuffer::new(capacity, 3, &obs_space, &Space::Discrete(2), 0);
    for (episode, len) in [(1, 4), (2, 3)] {
        for k in 0..len {
            let o = (episode * 10 + k) as f32;
            let last = k == len - 1;
            buffer.push(
                &[o],
                &Action::Discrete(k % 2),
                o,
                &[o + 1.0],
                last && episode == 1,
                last && episode == 2,
            );
        }
    }
    buffer
}

#[test]
fn sequence_windows_never_cross_episode_boundaries() {
    let buffer = sequence_buffer(100);
    // Logical steps: 0..4 = episode 1 (obs 10..13), 4..7 = episode 2 (obs 20..22).
    let batch = buffer.gather(&[4, 6, 2], 2);
    let layout = batch.layout;
    assert_eq!(layout.token_dim(), 4); // obs, one-hot(2), valid
    let w = layout.flat_dim();
    // First step of episode 2: only the last token is valid; no previous action.
    let first = &batch.windows[..w];
    assert_eq!(layout.valid(first), vec![false, false, true]);
    assert_eq!(layout.token(first, 2), &[20.0, 0.0, 0.0, 1.0]);
    assert!(first[..8].iter().all(|&v| v == 0.0));
    // Third step of episode 2: a full window 20, 21, 22 with previous actions 0 (one-hot) and 1.
    let third = &batch.windows[w..2 * w];
    assert_eq!(
        third,
        &[
            20.0, 0.0, 0.0, 1.0, 21.0, 1.0, 0.0, 1.0, 22.0, 0.0, 1.0, 1.0
        ]
    );
    // Its next window shifts in (o_{t+1} = 23, a_t = 0 one-hot).
    let next = &batch.next_windows[w..2 * w];
    assert_eq!(&next[..8], &third[4..]);
    assert_eq!(&next[8..], &[23.0, 1.0, 0.0, 1.0]);
    // Future observations: step 6 is the last of its (truncated) episode: one of two exists.
    assert_eq!(&batch.future[2..4], &[23.0, 0.0]);
    assert_eq!(&batch.future_mask[2..4], &[1.0, 0.0]);
    // Step 2 of episode 1 sees o_3 = 13 and o_4 = 14, both inside the episode.
    assert_eq!(&batch.future[4..6], &[13.0, 14.0]);
    assert_eq!(&batch.future_mask[4..6], &[1.0, 1.0]);
    assert_eq!(batch.actions, vec![0.0, 0.0, 0.0]);
    assert_eq!(batch.rewards, vec![20.0, 22.0, 12.0]);
    // Episode 1 terminated at its last step; episode 2 was truncated.
    assert_eq!(buffer.gather(&[3, 6], 1).terminated, vec![1.0, 0.0]);
}

#[test]
fn sequence_windows_treat_overwritten_steps_as_padding() {
    // Capacity 5 keeps logical steps 2..=6 of the 7 pushed: step 3's window (1, 2, 3) has lost
    // step 1, step 2's has lost 0 and 1; episode 2's step 6 is whole.
    let buffer = sequence_buffer(5);
    assert_eq!(buffer.len(), 5);
    let valid = |n: u64| {
        let batch = buffer.gather(&[n], 1);
        batch.layout.valid(&batch.windows)
    };
    assert_eq!(valid(3), vec![false, true, true]);
    assert_eq!(valid(2), vec![false, false, true]);
    assert_eq!(valid(6), vec![true, true, true]);
}

#[test]
fn sequence_sampling_is_seeded() {
    let mut a = sequence_buffer(100);
    let mut b = sequence_buffer(100);
    assert_eq!(a.sample(16, 2), b.sample(16, 2));
}

/// One transition as the tests below store it: (s, a, r, s', terminated, truncated).
type Row = (Vec<f32>, f32, f32, Vec<f32>, bool, bool);

/// `n` transitions of RepeatPreviousEasy-v0 seen through an 8-step history window, with
/// actions cycling through the suits (episodes of 51 steps, so several episode starts).
fn windowed_rows(n: usize, seed: u64) -> Vec<Row> {
    use cinder::env::Env;
    use cinder::env::wrappers::HistoryWindow;
    let mut env =
        HistoryWindow::new(cinder::env::make("RepeatPreviousEasy-v0").unwrap(), 8).unwrap();
    let mut observation = env.reset(Some(seed));
    let mut rows = Vec::new();
    for t in 0..n {
        let action = (t * 7 % 4) as f32;
        let step = env.step(&Action::Discrete(action as usize)).unwrap();
        let next = step.observation.clone();
        rows.push((
            observation,
            action,
            step.reward as f32,
            next.clone(),
            step.terminated,
            step.truncated,
        ));
        observation = if step.terminated || step.truncated {
            env.reset(None)
        } else {
            next
        };
    }
    rows
}

fn push_row(buffer: &mut ReplayBuffer, row: &Row) {
    buffer.push(Transition {
        observation: &row.0,
        action: &[row.1],
        reward: row.2,
        next_observation: &row.3,
        terminated: row.4,
        truncated: row.5,
    });
}

/// A flat buffer and a token-by-token one over the same 8-step windows.
fn flat_and_windowed(capacity: usize, obs_dim: usize) -> (ReplayBuffer, ReplayBuffer) {
    let flat = ReplayBuffer::new(capacity, obs_dim, 1, 3);
    let windowed = ReplayBuffer::new(capacity, obs_dim, 1, 3).with_history_window(Some(8));
    assert!(!flat.stores_windows() && windowed.stores_windows());
    (flat, windowed)
}

fn assert_same_contents(a: &ReplayBuffer, b: &ReplayBuffer) {
    assert_eq!(a.len(), b.len());
    for i in 0..a.len() {
        assert_eq!(a.get(i), b.get(i), "slot {i}");
    }
}

#[test]
fn windowed_replay_reads_back_bit_for_bit_what_a_flat_one_stores() {
    let rows = windowed_rows(1_000, 4);
    let obs_dim = rows[0].0.len();
    // Capacity 300 of 1,000 pushes: the ring overwrites and the token log is released.
    let (mut flat, mut windowed) = flat_and_windowed(300, obs_dim);
    for row in &rows {
        push_row(&mut flat, row);
        push_row(&mut windowed, row);
    }
    assert_same_contents(&flat, &windowed);
    for _ in 0..5 {
        assert_eq!(flat.sample(64), windowed.sample(64));
    }
    // Flat: 2 windows of 8 tokens a row; windowed: about one token a row (plus the released
    // prefix, compacted at half the log, and one key frame per episode start).
    let (f, w) = (flat.observation_values(), windowed.observation_values());
    assert!(w * 5 < f, "windowed holds {w} values, flat {f}");
}

#[test]
fn windowed_replay_keeps_windows_of_interleaved_episodes_exactly() {
    // Two env streams pushed alternately: no window is the previous next window, so each is
    // stored whole (a key frame) and must still read back exactly.
    let (a, b) = (windowed_rows(120, 1), windowed_rows(120, 2));
    let obs_dim = a[0].0.len();
    let (mut flat, mut windowed) = flat_and_windowed(100, obs_dim);
    for (ra, rb) in a.iter().zip(&b) {
        for row in [ra, rb] {
            push_row(&mut flat, row);
            push_row(&mut windowed, row);
        }
    }
    assert_same_contents(&flat, &windowed);
    assert_eq!(flat.sample(32), windowed.sample(32));
}

#[test]
fn windowed_replay_checkpoints_restore_into_either_layout() {
    use cinder::train::TrainingState;
    let rows = windowed_rows(700, 5);
    let obs_dim = rows[0].0.len();
    let (mut flat, mut windowed) = flat_and_windowed(250, obs_dim);
    for row in &rows[..400] {
        push_row(&mut flat, row);
        push_row(&mut windowed, row);
    }
    let saved = |buffer: &ReplayBuffer| {
        let mut state = TrainingState::new(true);
        buffer.save_state(&mut state, "replay");
        state
    };
    let (flat_state, windowed_state) = (saved(&flat), saved(&windowed));
    for state in [&flat_state, &windowed_state] {
        let (mut into_flat, mut into_windowed) = flat_and_windowed(250, obs_dim);
        into_flat.load_state(state, "replay").unwrap();
        into_windowed.load_state(state, "replay").unwrap();
        assert!(into_windowed.stores_windows());
        assert_same_contents(&flat, &into_flat);
        assert_same_contents(&flat, &into_windowed);
        // Training on: the restored buffers sample and fill as the uninterrupted one.
        let (mut reference, mut a, mut b) = (flat.clone(), into_flat, into_windowed);
        for row in &rows[400..] {
            for buffer in [&mut reference, &mut a, &mut b] {
                push_row(buffer, row);
            }
        }
        let batch = reference.sample(64);
        assert_eq!(batch, a.sample(64));
        assert_eq!(batch, b.sample(64));
    }
    // The windowed checkpoint is the smaller one.
    let values = |state: &TrainingState, field: &str| {
        state
            .f32(&format!("replay/replay.{field}"))
            .map(|(_, v)| v.len())
            .unwrap_or(0)
    };
    assert!(values(&windowed_state, "window_tokens") * 5 < values(&flat_state, "observations") * 2);

    // A damaged reference list is an error, not a panic.
    let mut damaged = windowed_state.clone();
    let key = "replay/replay.observation_refs";
    let bytes = damaged.stored_bytes(key).unwrap().to_vec();
    damaged.put_bytes(key, bytes[..bytes.len() - 5].to_vec());
    let (_, mut into) = flat_and_windowed(250, obs_dim);
    let error = into.load_state(&damaged, "replay").unwrap_err().to_string();
    assert!(error.contains("observation_refs"), "{error}");
    let mut pointing_outside = windowed_state.clone();
    let mut bytes = pointing_outside.stored_bytes(key).unwrap().to_vec();
    bytes[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    pointing_outside.put_bytes(key, bytes);
    assert!(into.load_state(&pointing_outside, "replay").is_err());
}

/// A windowed buffer of capacity 2 over windows of 2 one-value tokens, after two pushes, and
/// its saved state.
fn tiny_windowed_state() -> (ReplayBuffer, cinder::train::TrainingState) {
    let mut buffer = ReplayBuffer::new(2, 2, 1, 0).with_history_window(Some(2));
    for (obs, next) in [([1.0, 2.0], [2.0, 3.0]), ([2.0, 3.0], [3.0, 4.0])] {
        push_row(
            &mut buffer,
            &(obs.to_vec(), 0.0, 0.0, next.to_vec(), false, false),
        );
    }
    let mut state = cinder::train::TrainingState::new(true);
    buffer.save_state(&mut state, "replay");
    (buffer, state)
}

fn refs(pairs: &[(u64, u32)]) -> Vec<u8> {
    pairs
        .iter()
        .flat_map(|(end, valid)| end.to_le_bytes().into_iter().chain(valid.to_le_bytes()))
        .collect()
}

#[test]
fn a_windowed_checkpoint_out_of_push_order_is_rebuilt_not_trusted() {
    // References that read fine but break push order: row 1's window starts before row 0's
    // next window. Adopted as saved, the next overwrite released tokens still in use.
    let (_, mut state) = tiny_windowed_state();
    state.put_f32(
        "replay/replay.window_tokens",
        vec![4, 1],
        vec![1.0, 2.0, 3.0, 4.0],
    );
    state.put_value("replay/replay.window", &(2usize, 0u64, Some((4u64, 2u32))));
    state.put_value("replay/replay.cursor", &(2usize, 0usize, 2usize));
    state.put_bytes("replay/replay.observation_refs", refs(&[(2, 2), (4, 2)]));
    state.put_bytes(
        "replay/replay.next_observation_refs",
        refs(&[(4, 2), (2, 2)]),
    );
    let mut buffer = ReplayBuffer::new(2, 2, 1, 0).with_history_window(Some(2));
    buffer.load_state(&state, "replay").unwrap();
    assert_eq!(buffer.get(0).observation, vec![1.0, 2.0]);
    assert_eq!(buffer.get(1).next_observation, vec![1.0, 2.0]);
    for step in 0..4 {
        let obs = vec![3.0 + step as f32, 4.0 + step as f32];
        let next = vec![4.0 + step as f32, 5.0 + step as f32];
        push_row(
            &mut buffer,
            &(obs.clone(), 0.0, 0.0, next.clone(), false, false),
        );
        let newest = step % 2;
        assert_eq!(buffer.get(newest).observation, obs);
        assert_eq!(buffer.get(newest).next_observation, next);
        let _ = buffer.get(1 - newest);
    }
}

#[test]
fn a_windowed_checkpoint_with_token_numbers_near_the_end_of_u64_is_refused() {
    let (_, mut state) = tiny_windowed_state();
    state.put_value(
        "replay/replay.window",
        &(2usize, u64::MAX - 1, None::<(u64, u32)>),
    );
    let mut buffer = ReplayBuffer::new(2, 2, 1, 0).with_history_window(Some(2));
    let error = buffer.load_state(&state, "replay").unwrap_err().to_string();
    assert!(error.contains("token log"), "{error}");
}

#[test]
fn a_checkpoint_of_another_window_length_is_stored_in_the_buffers_own() {
    // Saved with windows of 4 two-value tokens; loaded by a buffer of 2 four-value tokens,
    // which must then append one 4-value token per shifted push, not whole windows.
    let window = |t: usize| -> Vec<f32> { (0..8).map(|i| (t * 4 + i) as f32 + 1.0).collect() };
    let row = |t: usize| (window(t), 0.0, 0.0, window(t + 1), false, false);
    let mut saved = ReplayBuffer::new(100, 8, 1, 0).with_history_window(Some(4));
    for t in 0..10 {
        push_row(&mut saved, &row(t));
    }
    let mut state = cinder::train::TrainingState::new(true);
    saved.save_state(&mut state, "replay");
    let mut buffer = ReplayBuffer::new(100, 8, 1, 0).with_history_window(Some(2));
    buffer.load_state(&state, "replay").unwrap();
    assert_same_contents(&saved, &buffer);
    let before = buffer.observation_values();
    for t in 10..30 {
        push_row(&mut buffer, &row(t));
    }
    assert_eq!(buffer.observation_values() - before, 20 * 4);
}

#[test]
fn a_window_longer_than_the_observation_keeps_flat_rows() {
    // (observation length, window length, stored token by token)
    for (obs_dim, window, windowed) in [
        (0, 4, false),
        (2, 4, false),
        (6, 4, false),
        (8, 1, false),
        (8, 4, true),
    ] {
        let buffer = ReplayBuffer::new(10, obs_dim, 1, 0).with_history_window(Some(window));
        assert_eq!(
            buffer.stores_windows(),
            windowed,
            "{obs_dim} values, L = {window}"
        );
    }
}
