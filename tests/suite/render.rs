//! Frames of the built-in envs (`Env::render`) and videos of episodes (`cinder::video`,
//! `cinder record --video`). That the frames look like Gymnasium's own is checked pixel by
//! pixel against Gymnasium in tests/python/test_render.py and tests/gymnasium.rs.

use std::process::Command;

use cinder::env::render::Frame;
use cinder::env::{Action, Env, make};

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cinder-render-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn frame_after_reset(id: &str) -> Frame {
    let mut env = make(id).unwrap();
    assert!(
        env.render().is_none(),
        "{id} drew a frame before its first reset"
    );
    env.reset(Some(0));
    env.render().unwrap_or_else(|| panic!("{id} does not draw"))
}

fn share_of(frame: &Frame, color: [u8; 3]) -> f64 {
    let n = frame.width * frame.height;
    (0..n)
        .filter(|i| frame.pixels[i * 3..i * 3 + 3] == color)
        .count() as f64
        / n as f64
}

#[test]
fn every_drawn_env_has_gymnasiums_frame_size() {
    for (id, size) in [
        ("CartPole-v1", (600, 400)),
        ("ContinuousCartPole-v0", (600, 400)),
        ("Pendulum-v1", (500, 500)),
        ("MountainCar-v0", (600, 400)),
        ("MountainCarContinuous-v0", (600, 400)),
        ("Acrobot-v1", (500, 500)),
        ("FrozenLake-v1", (256, 256)),
        ("Taxi-v4", (536, 456)),
        ("LectureGrid-v0", (192, 128)),
        ("RepeatPreviousEasy-v0", (512, 48)),
        ("TMazePassive-v0", (1020, 60)),
        ("CountRecallEasy-v0", (520, 40)),
    ] {
        let f = frame_after_reset(id);
        assert_eq!((f.width, f.height), size, "{id}");
        assert_eq!(f.pixels.len(), size.0 * size.1 * 3, "{id}");
    }
    // An 8×8 lake is Gymnasium's 512 × 512 board.
    let mut kwargs = cinder::env::Kwargs::new();
    kwargs.insert("map_name".into(), "8x8".into());
    let mut lake = cinder::env::make_with("FrozenLake-v1", &kwargs).unwrap();
    lake.reset(Some(0));
    let f = lake.render().unwrap();
    assert_eq!((f.width, f.height), (512, 512));
}

#[test]
fn an_upright_pole_is_drawn_above_the_cart_after_the_flip() {
    let mut env = make("CartPole-v1").unwrap();
    env.reset(Some(0));
    env.set_state(&[0.0, 0.0, 0.0, 0.0]).unwrap();
    let f = env.render().unwrap();
    // Gymnasium's scene in y-up coordinates: the cart's top at y = 115, the pole up to
    // y = 107.5 + 120; flipped, the pole is in rows 173..292 of the middle column.
    let pole = [202, 152, 101];
    assert_eq!(f.pixel(300, 200), pole);
    assert_eq!(f.pixel(300, 150), [255, 255, 255]);
    assert_eq!(f.pixel(280, 295), [0, 0, 0]); // the cart
    // A state to the right moves the cart right.
    env.set_state(&[1.0, 0.0, 0.0, 0.0]).unwrap();
    let moved = env.render().unwrap();
    assert_eq!(moved.pixel(280, 295), [255, 255, 255]);
    assert_eq!(moved.pixel(280 + 125, 295), [0, 0, 0]);
    assert!(share_of(&f, pole) > 0.004 && share_of(&moved, pole) > 0.004);
}

#[test]
fn the_agent_moves_on_the_grid_boards() {
    let mut env = make("FrozenLakeDeterministic-v1").unwrap();
    env.reset(Some(0));
    let before = env.render().unwrap();
    env.step(&Action::Discrete(2)).unwrap(); // right
    let after = env.render().unwrap();
    let agent = [200, 40, 40];
    // Cell (0, 0) holds the agent first, cell (0, 1) after the move.
    assert_eq!(before.pixel(32, 32), agent);
    assert_ne!(after.pixel(32, 32), agent);
    assert_eq!(after.pixel(96, 32), agent);
}

#[test]
fn a_gif_holds_every_frame_at_its_size() {
    let dir = tmp("gif");
    let mut env = make("Pendulum-v1").unwrap();
    let mut frames = Vec::new();
    env.reset(Some(0));
    for _ in 0..5 {
        frames.push(env.render().unwrap());
        env.step(&Action::Continuous(vec![2.0])).unwrap();
    }
    let path = dir.join("pendulum.gif");
    cinder::video::write(&path, &frames, 30).unwrap();
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options
        .read_info(std::fs::File::open(&path).unwrap())
        .unwrap();
    assert_eq!((decoder.width(), decoder.height()), (500, 500));
    let mut decoded = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 3); // hundredths of a second at 30 fps
        decoded.push(frame.buffer.to_vec());
    }
    assert_eq!(decoded.len(), 5);
    // The palette keeps the scene's colours: the first frame's rod pixel reads back as drawn.
    let i = (200 * 500 + 250) * 4;
    let rod = &frames[0].pixels[(200 * 500 + 250) * 3..(200 * 500 + 250) * 3 + 3];
    let back = &decoded[0][i..i + 3];
    assert!(
        rod.iter().zip(back).all(|(a, b)| a.abs_diff(*b) <= 8),
        "{rod:?} vs {back:?}"
    );
}

#[test]
fn bad_videos_are_typed_errors() {
    let dir = tmp("bad");
    let f = frame_after_reset("CartPole-v1");
    let g = frame_after_reset("Pendulum-v1");
    let err = |r: cinder::Result<()>| r.unwrap_err().to_string();
    assert!(err(cinder::video::write(&dir.join("a.gif"), &[], 30)).contains("no frames"));
    assert!(
        err(cinder::video::write(
            &dir.join("a.avi"),
            std::slice::from_ref(&f),
            30
        ))
        .contains(".avi")
    );
    assert!(err(cinder::video::write(&dir.join("a.gif"), &[f, g], 30)).contains("600×400"));
    // A run of MP4 without ffmpeg names what is missing.
    let has_ffmpeg = Command::new("ffmpeg").arg("-version").output().is_ok();
    let mp4 = cinder::video::write(&dir.join("a.mp4"), &[frame_after_reset("CartPole-v1")], 30);
    if has_ffmpeg {
        mp4.unwrap();
    } else {
        assert!(err(mp4).contains("ffmpeg"));
    }
}

#[test]
fn record_video_films_a_shipped_model() {
    let dir = tmp("cli");
    let models = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let gif = dir.join("dqn.gif");
    let out = Command::new(env!("CARGO_BIN_EXE_cinder"))
        .args(["record"])
        .arg(models.join("dqn-CartPole-v1.safetensors"))
        .arg("--video")
        .arg(&gif)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    // The shipped DQN balances the pole for the whole 500 steps: 501 frames at 50 fps.
    assert_eq!(line["frames"], 501);
    assert_eq!(line["fps"], 50);
    assert!(std::fs::metadata(&gif).unwrap().len() > 10_000);
}

/// A user's env that does not draw itself: CartPole without `render`.
struct Undrawn(Box<dyn Env>);

impl Env for Undrawn {
    fn spec(&self) -> cinder::env::EnvSpec {
        self.0.spec()
    }
    fn observation_space(&self) -> &cinder::env::Space {
        self.0.observation_space()
    }
    fn action_space(&self) -> &cinder::env::Space {
        self.0.action_space()
    }
    fn reset(&mut self, seed: Option<u64>) -> Vec<f32> {
        self.0.reset(seed)
    }
    fn step(&mut self, action: &Action) -> Result<cinder::env::Step, cinder::env::EnvError> {
        self.0.step(action)
    }
}

#[test]
fn filming_an_env_that_does_not_draw_is_a_typed_error_and_a_run_only_warns() {
    let device = cinder::config::Backend::Flex.device();
    let mut env = Undrawn(make("CartPole-v1").unwrap());
    let mut agent =
        cinder::agent::build("dqn", &Default::default(), Some(0), &env, &device).unwrap();
    let err = cinder::video::record_episodes(agent.as_mut(), &mut env, 1, 0).unwrap_err();
    assert!(err.to_string().contains("does not render"), "{err}");
    // In a run with video_every: one warning (on stderr), no videos, and the run trains on.
    let dir = tmp("undrawn");
    let mut eval_env = Undrawn(make("CartPole-v1").unwrap());
    let config = cinder::config::TrainConfig {
        total_steps: 300,
        video_every: 100,
        ..cinder::config::TrainConfig::default()
    };
    let report = cinder::train::Trainer::new(config)
        .run_dir(&dir)
        .eval_env(&mut eval_env)
        .run(agent.as_mut(), &mut env)
        .unwrap();
    assert_eq!(report.steps, 300);
    assert!(!dir.join("videos").exists());
}

#[test]
fn video_every_films_evaluation_episodes_and_changes_no_number() {
    let dir = tmp("train");
    let train = |out: &str, extra: &[&str]| {
        let o = Command::new(env!("CARGO_BIN_EXE_cinder"))
            .args([
                "train",
                "--algo",
                "dqn",
                "--env",
                "CartPole-v1",
                "--steps",
                "1200",
            ])
            .args(["--eval-freq", "600", "--no-progress", "--out"])
            .arg(dir.join(out))
            .args(extra)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o
    };
    train("filmed", &["--video-every", "600"]);
    train("plain", &[]);
    let videos = dir.join("filmed").join("videos");
    for step in [600, 1200] {
        let gif = videos.join(format!("step-{step}.gif"));
        assert!(
            std::fs::metadata(&gif).unwrap().len() > 1_000,
            "{}",
            gif.display()
        );
    }
    let tensors =
        |run: &str| crate::common::checkpoint_tensors(&dir.join(run).join("model.safetensors"));
    assert_eq!(tensors("filmed"), tensors("plain"));
    assert!(!dir.join("plain").join("videos").exists());
}
