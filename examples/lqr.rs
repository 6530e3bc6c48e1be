//! LQR on ContinuousCartPole-v0 and Pendulum-v1, linearised about upright: the model, the
//! Riccati solution, the balance runs that docs/lqr.md reports, the finite-horizon gains, and
//! (given an output directory) the closed-loop figures.
//!
//! `cargo run --release --example lqr [FIGURE_DIR [svg|png]]`

use cinder::agent::Agent;
use cinder::agent::lqr::{Lqr, LqrConfig, solve_finite_horizon, spectral_radius};
use cinder::config::Backend;
use cinder::env::{Env, make};
use cinder::plot::{PlotOptions, Series, plot};
use faer::Mat;

fn print_matrix(name: &str, m: &Mat<f64>) {
    println!("{name} =");
    for i in 0..m.nrows() {
        let row: Vec<String> = (0..m.ncols())
            .map(|j| format!("{:>12.6}", m[(i, j)]))
            .collect();
        println!("  [{}]", row.join(" "));
    }
}

/// Solves the preset's LQR for `env_id` and prints what the solve found.
fn solve(env_id: &str) -> cinder::Result<(Lqr, Box<dyn Env>)> {
    let device = Backend::Flex.device();
    let mut env = make(env_id)?;
    let mut agent = Lqr::new(LqrConfig::from_preset(env_id)?, env.as_ref(), &device)?;
    let report = agent.fit(env.as_mut())?.clone();
    let controller = agent.controller().expect("fit computes the controller");
    println!("== {env_id}");
    print_matrix("A (finite differences)", &controller.model.a);
    print_matrix("B (finite differences)", &controller.model.b);
    print_matrix("K", &controller.gain);
    print_matrix("P", &controller.cost_to_go);
    println!(
        "Riccati iterations {}, DARE residual (max |entry|) {:.3e}, spectral radius of A {:.6} \
         (open loop) and of A − BK {:.6}, |finite differences − analytic| ≤ {:.3e}",
        report.iterations,
        report.dare_residual,
        spectral_radius(controller.model.a.as_ref())?,
        report.closed_loop_spectral_radius,
        report.linearisation_gap
    );
    Ok((agent, env))
}

/// Runs one episode from `reset(seed)` (and `start` as the state, if given); returns the
/// return, the length and the trajectory of states read from the observations.
fn rollout(
    agent: &mut Lqr,
    env: &mut dyn Env,
    seed: u64,
    start: Option<&[f64]>,
) -> cinder::Result<(f64, usize, Vec<Vec<f64>>)> {
    let mut obs = env.reset(Some(seed));
    if let Some(s) = start {
        obs = env.set_state(s)?;
    }
    let mut states = vec![agent.plant().state_of(&obs)?];
    let (mut ret, mut len) = (0.0, 0);
    loop {
        let action = agent.act(&obs, true)?;
        let step = env.step(&action)?;
        ret += step.reward;
        len += 1;
        states.push(agent.plant().state_of(&step.observation)?);
        if step.done() {
            return Ok((ret, len, states));
        }
        obs = step.observation;
    }
}

fn series(label: String, states: &[Vec<f64>], component: usize) -> Series {
    Series {
        label,
        points: states
            .iter()
            .enumerate()
            .map(|(t, s)| (t as u64, s[component]))
            .collect(),
    }
}

fn main() -> cinder::Result<()> {
    let figures = std::env::args().nth(1).map(std::path::PathBuf::from);
    let format = std::env::args().nth(2).unwrap_or_else(|| "svg".into());

    // Cart-pole: 20 start states (the env's own reset, seeds 0–19), 500 steps each.
    let (mut agent, mut env) = solve("ContinuousCartPole-v0")?;
    println!("seed  return  max|x|    max|θ|    |x_500|   |θ_500|");
    let mut theta_curves = Vec::new();
    for seed in 0..20 {
        let (ret, _, states) = rollout(&mut agent, env.as_mut(), seed, None)?;
        let max = |c: usize| states.iter().map(|s| s[c].abs()).fold(0.0, f64::max);
        let last = states.last().expect("a rollout has states");
        println!(
            "{seed:>4}  {ret:>6.1}  {:.2e}  {:.2e}  {:.2e}  {:.2e}",
            max(0),
            max(2),
            last[0].abs(),
            last[2].abs()
        );
        theta_curves.push(series(format!("seed {seed}"), &states, 2));
    }

    // Finite horizon on the same linear model: K_0 of a long horizon is the infinite-horizon K.
    let controller = agent.controller().expect("solved").clone();
    let config = agent.config();
    let cost = config.cost(4, 1);
    for horizon in [10, 50, 200, 500] {
        let fh = solve_finite_horizon(&controller.model, &cost, &cost.q, horizon)?;
        let k0 = &fh.gains[0];
        let gap = (0..4)
            .map(|j| (k0[(0, j)] - controller.gain[(0, j)]).abs())
            .fold(0.0, f64::max);
        println!("finite horizon N = {horizon:>3}: max |K_0 − K| = {gap:.3e}");
    }

    // Pendulum: from rest at θ₀ ∈ [−0.3, 0.3], 200 steps.
    let (mut agent, mut env) = solve("Pendulum-v1")?;
    println!("θ₀     return    |θ_200|   |θ̇_200|");
    let mut pendulum_curves = Vec::new();
    for i in 0..=6 {
        let theta0 = -0.3 + 0.1 * i as f64;
        let (ret, _, states) = rollout(&mut agent, env.as_mut(), 0, Some(&[theta0, 0.0]))?;
        let last = states.last().expect("a rollout has states");
        println!(
            "{theta0:>5.2}  {ret:>8.3}  {:.2e}  {:.2e}",
            last[0].abs(),
            last[1].abs()
        );
        pendulum_curves.push(series(format!("start θ = {theta0:.1}"), &states, 0));
    }
    // Where the clipped controller still stabilises: a map of start states at rest and moving.
    println!(
        "start states that end within 1e-3 rad of upright after 200 steps: '#' without ever \
         passing |θ| = π/2, '+' after falling and swinging round, '.' not upright"
    );
    println!("  θ̇₀ \\ θ₀  -0.6 … 0.6 in steps of 0.05");
    for j in 0..=16 {
        let theta_dot0 = 2.0 - 0.25 * f64::from(j);
        let row: String = (0..=24)
            .map(|i| {
                let start = [-0.6 + 0.05 * f64::from(i), theta_dot0];
                let (_, _, states) = rollout(&mut agent, env.as_mut(), 0, Some(&start))?;
                let last = states.last().expect("a rollout has states");
                let swung = states
                    .iter()
                    .any(|s| s[0].abs() > std::f64::consts::FRAC_PI_2);
                Ok(match (last[0].abs() < 1e-3, swung) {
                    (true, false) => '#',
                    (true, true) => '+',
                    (false, _) => '.',
                })
            })
            .collect::<cinder::Result<String>>()?;
        println!("  {theta_dot0:>5.2}  {row}");
    }
    // The env's own resets (θ uniform in [−π, π], θ̇ in [−1, 1]): mostly far from upright.
    println!("seed  θ₀      θ̇₀      return    at the end (swung past |θ| = π/2 on the way)");
    let mut returns = Vec::new();
    for seed in 0..20 {
        let obs = env.reset(Some(seed));
        let start = agent.plant().state_of(&obs)?;
        let (ret, _, states) = rollout(&mut agent, env.as_mut(), seed, None)?;
        let last = states.last().expect("a rollout has states");
        let swung = states
            .iter()
            .any(|s| s[0].abs() > std::f64::consts::FRAC_PI_2);
        let end = match (last[0].abs() < 1e-3, swung) {
            (true, false) => "upright",
            (true, true) => "upright (swung)",
            (false, _) => "not upright",
        };
        println!(
            "{seed:>4}  {:>6.3}  {:>6.3}  {ret:>9.2}  {end}",
            start[0], start[1]
        );
        returns.push(ret);
    }
    let eval = cinder::train::evaluate(&mut agent, env.as_mut(), 20, 0, true)?;
    println!(
        "Pendulum-v1, the env's own resets (seeds 0–19): {:.1} ± {:.1}",
        eval.mean, eval.std
    );

    if let Some(dir) = figures {
        plot(
            &theta_curves,
            &dir.join(format!("lqr-ContinuousCartPole-v0.{format}")),
            &PlotOptions {
                title:
                    "LQR on ContinuousCartPole-v0: pole angle θ from 20 start states (seeds 0-19)"
                        .into(),
                x_label: "env steps".into(),
                y_label: "θ (rad)".into(),
                reference: None,
                size: (900, 640),
            },
        )?;
        plot(
            &pendulum_curves,
            &dir.join(format!("lqr-Pendulum-v1.{format}")),
            &PlotOptions {
                title: "LQR on Pendulum-v1: angle θ from rest at |θ| up to 0.3".into(),
                x_label: "env steps".into(),
                y_label: "θ (rad)".into(),
                reference: None,
                size: (900, 540),
            },
        )?;
        println!("figures in {}", dir.display());
    }
    Ok(())
}
