//! Videos of episodes from [`Env::render`] frames: an animated GIF through the `gif` crate, or
//! an MP4 through `ffmpeg` where it is on `PATH` (H.264, as Gymnasium's `RecordVideo` writes
//! through MoviePy's ffmpeg) — there is no pure-Rust H.264 encoder in the crates this build
//! uses, and without `ffmpeg` an MP4 is a clear error.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

use crate::agent::Agent;
use crate::env::{Env, Frame};
use crate::error::{Error, Result};

/// Frames per second Gymnasium gives each env's `metadata["render_fps"]` (30 elsewhere).
pub fn frames_per_second(env_id: &str) -> u32 {
    match env_id {
        "CartPole-v1" | "ContinuousCartPole-v0" => 50,
        "Acrobot-v1" => 15,
        id if id.starts_with("FrozenLake") || id.starts_with("Taxi") => 4,
        _ => 30,
    }
}

/// A frame budget that keeps a video of a never-ending episode from filling the disk.
pub const MAX_FRAMES: usize = 100_000;

/// Plays `episodes` episodes of `agent` (its deterministic action) on `env` from seeds
/// `seed, seed + 1, …` and returns every frame: the start of each episode and the state after
/// each step. An env that does not render is an error.
pub fn record_episodes<A: Agent + ?Sized>(
    agent: &mut A,
    env: &mut dyn Env,
    episodes: usize,
    seed: u64,
) -> Result<Vec<Frame>> {
    let id = env.spec().id;
    let no_frames = || {
        Error::Video(format!(
            "{id} does not render frames (built-in classic-control and grid envs do; gym: envs \
             with --env-kwargs '{{\"render_mode\": \"rgb_array\"}}')"
        ))
    };
    let mut frames = Vec::new();
    for e in 0..episodes {
        let mut obs = env.reset(Some(seed.wrapping_add(e as u64)));
        frames.push(env.render().ok_or_else(no_frames)?);
        loop {
            agent.set_action_masks(env.action_mask().as_deref())?;
            let action = agent.act(&obs, true)?;
            let step = env.step(&action)?;
            frames.push(env.render().ok_or_else(no_frames)?);
            if frames.len() >= MAX_FRAMES {
                return Err(Error::Video(format!(
                    "more than {MAX_FRAMES} frames: record fewer or shorter episodes"
                )));
            }
            if step.done() {
                break;
            }
            obs = step.observation;
        }
    }
    Ok(frames)
}

/// Writes `frames` at `fps` to `path`: `.gif` (an animated GIF, looping) or `.mp4` (through
/// `ffmpeg`). Every frame must have the first one's size. The file is written atomically.
pub fn write(path: &Path, frames: &[Frame], fps: u32) -> Result<()> {
    let first = frames
        .first()
        .ok_or_else(|| Error::Video("no frames to write".into()))?;
    if let Some(f) = frames
        .iter()
        .find(|f| (f.width, f.height) != (first.width, first.height))
    {
        return Err(Error::Video(format!(
            "frames of {}×{} and {}×{} in one video",
            first.width, first.height, f.width, f.height
        )));
    }
    if first.width > u16::MAX as usize || first.height > u16::MAX as usize {
        return Err(Error::Video(format!(
            "{}×{} frames are too large for a video",
            first.width, first.height
        )));
    }
    let extension = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    let bytes = match extension.as_str() {
        "gif" => gif_bytes(frames, fps)?,
        "mp4" => mp4_bytes(frames, fps)?,
        other => {
            return Err(Error::Video(format!(
                "{}: unknown video format `.{other}` (use .gif or .mp4)",
                path.display()
            )));
        }
    };
    crate::checkpoint::atomic_write(path, &bytes)?;
    Ok(())
}

fn gif_bytes(frames: &[Frame], fps: u32) -> Result<Vec<u8>> {
    let (w, h) = (frames[0].width as u16, frames[0].height as u16);
    let mut out = Vec::new();
    {
        let mut encoder = gif::Encoder::new(&mut out, w, h, &[])
            .map_err(|e| Error::Video(format!("GIF: {e}")))?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| Error::Video(format!("GIF: {e}")))?;
        // GIF delays are in hundredths of a second.
        let delay = (100.0 / fps.max(1) as f64).round().max(1.0) as u16;
        for frame in frames {
            // The scenes have a handful of colours: the fastest quantiser loses nothing.
            let mut f = gif::Frame::from_rgb_speed(w, h, &frame.pixels, 30);
            f.delay = delay;
            encoder
                .write_frame(&f)
                .map_err(|e| Error::Video(format!("GIF: {e}")))?;
        }
    }
    Ok(out)
}

fn mp4_bytes(frames: &[Frame], fps: u32) -> Result<Vec<u8>> {
    let (w, h) = (frames[0].width, frames[0].height);
    let dir = std::env::temp_dir().join(format!("cinder-video-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|source| Error::Io {
        path: dir.clone(),
        source,
    })?;
    let target = dir.join("out.mp4");
    let spawned = Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .args(["-s", &format!("{w}x{h}"), "-r", &fps.to_string(), "-i", "-"])
        .args(["-c:v", "libx264", "-pix_fmt", "yuv420p"])
        // H.264 in yuv420p needs even sides.
        .args(["-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
        .arg(&target)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match spawned {
        Ok(child) => child,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(Error::Video(
                "MP4 needs `ffmpeg` on PATH (with libx264), which is not installed here; \
                 install it (Debian: apt install ffmpeg) or write a .gif"
                    .into(),
            ));
        }
        Err(e) => return Err(Error::Video(format!("could not start ffmpeg: {e}"))),
    };
    let written = {
        let stdin = child.stdin.as_mut().expect("stdin is piped");
        frames.iter().try_for_each(|f| stdin.write_all(&f.pixels))
    };
    drop(child.stdin.take());
    let output = child
        .wait_with_output()
        .map_err(|e| Error::Video(format!("ffmpeg: {e}")))?;
    let result = match (written, output.status.success()) {
        (Ok(()), true) => std::fs::read(&target).map_err(|source| Error::Io {
            path: target.clone(),
            source,
        }),
        _ => Err(Error::Video(format!(
            "ffmpeg failed: {}",
            String::from_utf8_lossy(&output.stderr).trim()
        ))),
    };
    let _ = std::fs::remove_dir_all(&dir);
    result
}
