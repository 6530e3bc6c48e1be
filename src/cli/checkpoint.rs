//! `eval`, `record`, `act` and `export`: what a checkpoint does on its own.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;
use serde_json::json;

use super::{backend, check_episodes, same_file};
use cinder::Error;
use cinder::agent;
use cinder::config::{Backend, ConfigError};
use cinder::env::make_from_spec;
use cinder::train::evaluate;

/// `cinder eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// The checkpoint.
    pub checkpoint: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sample actions instead of taking the deterministic one.
    #[arg(long)]
    pub stochastic: bool,
    /// CPU backend.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

/// `cinder record`.
#[derive(Args)]
pub struct RecordArgs {
    /// The checkpoint (the demonstrator, or the policy to film).
    pub checkpoint: PathBuf,
    /// Episodes to record (default 10 demonstrations, 1 video episode).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Seed of the first episode (episode i uses seed + i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sample actions instead of taking the deterministic one (demonstrations).
    #[arg(long)]
    pub stochastic: bool,
    /// Demonstrations file to write (.safetensors).
    #[arg(long, required_unless_present = "video")]
    pub out: Option<PathBuf>,
    /// A video of the deterministic policy to write instead: .gif, or .mp4 through ffmpeg.
    #[arg(long, conflicts_with_all = ["out", "stochastic"])]
    pub video: Option<PathBuf>,
    /// Frames per second of the video (default: the env's, as Gymnasium's render_fps).
    #[arg(long)]
    pub fps: Option<u32>,
    /// Keep every K-th frame of the video (at 1/K of the frame rate: the same speed, a
    /// smaller file).
    #[arg(long, default_value_t = 1)]
    pub stride: usize,
    /// CPU backend.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

/// `cinder act`.
#[derive(Args)]
pub struct ActArgs {
    /// The checkpoint.
    pub checkpoint: PathBuf,
    /// The observation, comma-separated.
    #[arg(long, allow_hyphen_values = true)]
    pub obs: String,
    /// CPU backend.
    #[arg(long, default_value = "flex")]
    pub backend: String,
}

/// `cinder export`.
#[derive(Args)]
pub struct ExportArgs {
    /// The checkpoint.
    pub checkpoint: PathBuf,
    /// Transpose Linear weights to PyTorch's [out, in].
    #[arg(long)]
    pub torch_layout: bool,
    /// Output file.
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Evaluates the checkpoint on its env; one JSON line.
pub fn eval(a: EvalArgs) -> Result<ExitCode, Error> {
    check_episodes(a.episodes)?;
    let device = backend(&a.backend)?.device();
    let mut agent = agent::load(&a.checkpoint, &device)?;
    // The checkpoint's env spec, as the loaded agent read it.
    let spec = agent.info().env.clone();
    let mut environment = make_from_spec(&spec)?;
    agent.info().check_env(environment.as_ref())?;
    let result = evaluate(
        agent.as_mut(),
        environment.as_mut(),
        a.episodes,
        a.seed,
        !a.stochastic,
    )?;
    println!(
        "{}",
        json!({
            "env": spec.id,
            "algo": agent.algorithm(),
            "episodes": a.episodes,
            "mean": result.mean,
            "std": result.std,
            "mean_length": result.mean_length(),
            "deterministic": !a.stochastic,
            "seed": a.seed,
        })
    );
    Ok(ExitCode::SUCCESS)
}

/// Rolls the checkpoint out and writes its transitions as demonstrations; one JSON line.
pub fn record(a: RecordArgs) -> Result<ExitCode, Error> {
    if let Some(video) = &a.video {
        return record_video(&a, video);
    }
    let episodes = a.episodes.unwrap_or(10);
    check_episodes(episodes)?;
    let out = a.out.clone().expect("clap requires --out without --video");
    if same_file(&a.checkpoint, &out) {
        return Err(ConfigError::Invalid {
            field: "out".into(),
            message: format!(
                "{} is the checkpoint itself: the demonstrations would replace the model; \
                 choose another --out",
                out.display()
            ),
        }
        .into());
    }
    let device = backend(&a.backend)?.device();
    let mut agent = agent::load(&a.checkpoint, &device)?;
    let spec = agent.info().env.clone();
    let mut environment = make_from_spec(&spec)?;
    agent.info().check_env(environment.as_ref())?;
    let demos = cinder::data::Demonstrations::record(
        agent.as_mut(),
        environment.as_mut(),
        episodes,
        a.seed,
        a.stochastic,
    )?;
    demos.write(&out)?;
    let returns = demos.episode_returns();
    println!(
        "{}",
        json!({
            "written": out,
            "env": spec.id,
            "algo": agent.algorithm(),
            "episodes": episodes,
            "transitions": demos.len(),
            "return_mean": returns.iter().sum::<f64>() / returns.len().max(1) as f64,
        })
    );
    Ok(ExitCode::SUCCESS)
}

/// `cinder record --video`: the deterministic policy's episodes as a GIF or MP4; one JSON
/// line.
fn record_video(a: &RecordArgs, video: &std::path::Path) -> Result<ExitCode, Error> {
    let episodes = a.episodes.unwrap_or(1);
    check_episodes(episodes)?;
    if same_file(&a.checkpoint, video) {
        return Err(ConfigError::Invalid {
            field: "video".into(),
            message: format!(
                "{} is the checkpoint itself; choose another --video",
                video.display()
            ),
        }
        .into());
    }
    let device = backend(&a.backend)?.device();
    let mut agent = agent::load(&a.checkpoint, &device)?;
    let mut spec = agent.info().env.clone();
    if spec.id.starts_with(cinder::env::GYM_PREFIX) {
        // Gymnasium draws only envs made to.
        spec.kwargs
            .insert("render_mode".into(), serde_json::Value::from("rgb_array"));
    }
    let mut environment = make_from_spec(&spec)?;
    agent.info().check_env(environment.as_ref())?;
    let frames =
        cinder::video::record_episodes(agent.as_mut(), environment.as_mut(), episodes, a.seed)?;
    if a.stride == 0 {
        return Err(ConfigError::Invalid {
            field: "stride".into(),
            message: "keep at least every frame (stride 1)".into(),
        }
        .into());
    }
    let frames: Vec<_> = frames.into_iter().step_by(a.stride).collect();
    let fps = a
        .fps
        .unwrap_or_else(|| (cinder::video::frames_per_second(&spec.id) / a.stride as u32).max(1));
    if fps == 0 {
        return Err(ConfigError::Invalid {
            field: "fps".into(),
            message: "a video needs at least one frame per second".into(),
        }
        .into());
    }
    cinder::video::write(video, &frames, fps)?;
    println!(
        "{}",
        json!({
            "written": video,
            "env": spec.id,
            "algo": agent.algorithm(),
            "episodes": episodes,
            "frames": frames.len(),
            "fps": fps,
            "size": [frames[0].width, frames[0].height],
        })
    );
    Ok(ExitCode::SUCCESS)
}

/// The deterministic action and what the agent knows about it; one JSON line.
pub fn act(a: ActArgs) -> Result<ExitCode, Error> {
    let device = backend(&a.backend)?.device();
    let mut agent = agent::load(&a.checkpoint, &device)?;
    let observation = cinder::config::parse_floats(&a.obs, "obs")?;
    let info = agent.inspect(&observation)?;
    println!("{}", serde_json::to_string(&info).expect("serialisable"));
    Ok(ExitCode::SUCCESS)
}

/// Rewrites the checkpoint (in PyTorch's layout with `--torch-layout`); one JSON line.
pub fn export(a: ExportArgs) -> Result<ExitCode, Error> {
    if same_file(&a.checkpoint, &a.output) && a.torch_layout {
        return Err(ConfigError::Invalid {
            field: "output".into(),
            message: format!(
                "{} is the checkpoint itself: a PyTorch-layout export cannot be loaded back by \
                 cinder, so it must not replace the original; choose another -o",
                a.output.display()
            ),
        }
        .into());
    }
    let agent = agent::load(&a.checkpoint, &Backend::default().device())?;
    if a.torch_layout {
        agent.save_torch_layout(&a.output)?;
    } else {
        agent.save(&a.output)?;
    }
    println!(
        "{}",
        json!({ "written": a.output, "torch_layout": a.torch_layout })
    );
    Ok(ExitCode::SUCCESS)
}
