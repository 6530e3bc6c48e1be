//! Vectorised envs: same-step autoreset with the final observation kept, seeds `s + i`, the
//! thread-pool mode equal to the single-thread one, and bad batches refused.

use cinder::env::{self, Action, Env, EnvError, EnvSpec, Space, Step, VecEnv};
use rand::SeedableRng;
use rand::rngs::Xoshiro256PlusPlus;

fn random_actions(space: &Space, n: usize, rng: &mut Xoshiro256PlusPlus) -> Vec<Action> {
    (0..n).map(|_| space.sample(rng)).collect()
}

#[test]
fn copy_i_is_seeded_with_the_seed_plus_i() {
    let mut envs = VecEnv::make("Pendulum-v1", 3).unwrap();
    let rows = envs.reset(Some(40));
    for i in 0..3 {
        let mut single = env::make("Pendulum-v1").unwrap();
        assert_eq!(&rows[i * 3..(i + 1) * 3], single.reset(Some(40 + i as u64)));
    }
}

#[test]
fn a_truncated_episode_keeps_its_final_observation_and_the_row_starts_the_next() {
    let mut spec = EnvSpec::new("CartPole-v1");
    spec.max_episode_steps = Some(5);
    let mut envs = VecEnv::from_spec(&spec, 2).unwrap();
    let mut singles: Vec<Box<dyn Env>> = (0..2)
        .map(|_| env::make_from_spec(&spec).unwrap())
        .collect();
    envs.reset(Some(7));
    for (i, e) in singles.iter_mut().enumerate() {
        e.reset(Some(7 + i as u64));
    }
    // Alternate pushes keep CartPole up for five steps: the time limit ends the episodes.
    for t in 0..5 {
        let actions = vec![Action::Discrete(t % 2), Action::Discrete((t + 1) % 2)];
        let out = envs.step(&actions).unwrap();
        for (i, single) in singles.iter_mut().enumerate() {
            let step: Step = single.step(&actions[i]).unwrap();
            assert_eq!(out.terminated[i], step.terminated);
            assert_eq!(out.truncated[i], step.truncated);
            assert_eq!(out.rewards[i], step.reward);
            assert_eq!(out.next_observation(i), step.observation.as_slice());
            let row = &out.observations[i * 4..(i + 1) * 4];
            if t < 4 {
                assert!(!out.done(i) && out.final_observations[i].is_none());
                assert_eq!(row, step.observation.as_slice());
            } else {
                assert!(
                    out.truncated[i] && !out.terminated[i],
                    "the limit truncates"
                );
                assert_eq!(
                    out.final_observations[i].as_deref(),
                    Some(&step.observation[..])
                );
                // The row is the next episode's first observation, from the copy's own stream.
                assert_eq!(row, single.reset(None).as_slice());
                assert_ne!(row, step.observation.as_slice());
            }
        }
    }
}

#[test]
fn threads_give_the_same_arrays_as_one_thread() {
    for id in ["CartPole-v1", "Pendulum-v1"] {
        let mut one = VecEnv::make(id, 7).unwrap();
        let mut pool = VecEnv::make(id, 7).unwrap().with_threads(3).unwrap();
        assert_eq!(pool.threads(), 3);
        assert_eq!(one.reset(Some(1)), pool.reset(Some(1)));
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(2);
        let mut episodes_ended = 0;
        for _ in 0..600 {
            let actions = random_actions(one.action_space(), 7, &mut rng);
            let (a, b) = (one.step(&actions).unwrap(), pool.step(&actions).unwrap());
            episodes_ended += (0..7).filter(|&i| a.done(i)).count();
            assert_eq!(a, b, "{id}");
        }
        assert!(episodes_ended > 7, "{id}: the run crossed episode ends");
    }
}

struct OtherSpaces(Space);

impl Env for OtherSpaces {
    fn spec(&self) -> EnvSpec {
        EnvSpec::new("OtherSpaces")
    }
    fn observation_space(&self) -> &Space {
        &self.0
    }
    fn action_space(&self) -> &Space {
        &self.0
    }
    fn reset(&mut self, _: Option<u64>) -> Vec<f32> {
        vec![0.0; self.0.flat_dim()]
    }
    fn step(&mut self, _: &Action) -> Result<Step, EnvError> {
        unreachable!("never stepped")
    }
}

#[test]
fn bad_batches_and_mismatched_copies_are_refused() {
    assert!(matches!(
        VecEnv::make("CartPole-v1", 0),
        Err(EnvError::NoCopies)
    ));
    assert!(matches!(VecEnv::new(Vec::new()), Err(EnvError::NoCopies)));
    let err = VecEnv::new(vec![
        env::make("CartPole-v1").unwrap(),
        env::make("Acrobot-v1").unwrap(),
    ])
    .err()
    .unwrap();
    assert!(
        matches!(
            err,
            EnvError::CopiesDiffer {
                index: 1,
                role: "observation",
                ..
            }
        ),
        "{err}"
    );
    let mut envs = VecEnv::make("CartPole-v1", 2).unwrap();
    envs.reset(Some(0));
    let err = envs.step(&[Action::Discrete(0)]).err().unwrap();
    assert_eq!(
        err,
        EnvError::BatchSize {
            expected: 2,
            got: 1
        }
    );
    let err = envs.step_flat(&[0.0, 1.0, 0.0]).err().unwrap();
    assert_eq!(
        err,
        EnvError::BatchSize {
            expected: 2,
            got: 3
        }
    );
    assert!(matches!(
        envs.step(&[Action::Discrete(0), Action::Discrete(5)]),
        Err(EnvError::ActionOutOfRange { action: 5, n: 2 })
    ));
    assert!(
        VecEnv::make("CartPole-v1", 2)
            .unwrap()
            .with_threads(0)
            .is_err()
    );
    // A user's env the registry cannot make again gives one copy, not a panic.
    let mut own = OtherSpaces(Space::Discrete(3));
    assert_eq!(VecEnv::around(&mut own, 1).unwrap().len(), 1);
    let err = VecEnv::around(&mut own, 2).err().unwrap();
    assert!(
        err.to_string().contains("VecEnv of your own copies"),
        "{err}"
    );
}
