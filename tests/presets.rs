//! The presets shipped in models/presets/ (embedded in the binary).

use cinder::agent::{build, load, required_window};
use cinder::config::{Backend, PRESETS, Preset, json_kwargs};
use cinder::data::Demonstrations;
use cinder::env::{EnvError, EnvSpec, make, make_from_spec};

#[test]
fn every_embedded_preset_is_named_after_itself_and_builds_its_agent() {
    let device = Backend::Flex.device();
    assert!(
        PRESETS.len() >= 10,
        "only {} presets embedded",
        PRESETS.len()
    );
    for (name, text) in PRESETS {
        let preset = Preset::parse(text, name).unwrap_or_else(|e| panic!("{name}: {e}"));
        // `cinder train --algo A --env E` finds the preset by this name.
        assert_eq!(
            *name,
            format!("{}-{}", preset.algo, preset.env.replace(':', "-"))
        );
        builds_its_agent(name, text, &preset, &device);
    }
}

/// The presets in models/presets/baselines/ (run with `--preset`, not embedded): each is named
/// `<algo>-<variant>-<env>` and builds its agent.
#[test]
fn every_baseline_preset_builds_its_agent() {
    let device = Backend::Flex.device();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/presets/baselines");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap().flatten() {
        let path = entry.path();
        let name = path.file_stem().unwrap().to_string_lossy().into_owned();
        let text = std::fs::read_to_string(&path).unwrap();
        let preset = Preset::parse(&text, &name).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            name.starts_with(&format!("{}-", preset.algo))
                && name.ends_with(&format!("-{}", preset.env.replace(':', "-"))),
            "{name}: not <algo>-<variant>-<env> for {} on {}",
            preset.algo,
            preset.env
        );
        builds_its_agent(&name, &text, &preset, &device);
        checked += 1;
    }
    assert!(checked >= 2, "only {checked} baseline presets");
}

/// Builds `preset`'s env (wrapped as it asks) and agent, as `cinder train --preset` does.
fn builds_its_agent(name: &str, text: &str, preset: &Preset, device: &burn::tensor::Device) {
    let window =
        required_window(&preset.algo, &preset.agent).unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut spec = EnvSpec::new(preset.env.clone());
    spec.kwargs = json_kwargs(&preset.env_kwargs).unwrap();
    spec.observation_mask = preset.mask.clone();
    spec.history_window = preset.window.or(window);
    if let (Some(given), Some(needed)) = (preset.window, window) {
        assert_eq!(given, needed, "{name}: its window contradicts its agent's");
    }
    let env = match make_from_spec(&spec) {
        Ok(env) => env,
        // A Gymnasium preset in a build without the bridge: the error names the feature.
        Err(EnvError::NeedsFeature { feature, .. }) if !cfg!(feature = "gymnasium") => {
            assert_eq!(feature, "gymnasium");
            assert!(preset.env.starts_with("gym:"), "{name}");
            return;
        }
        Err(e) => panic!("{name}: {e}"),
    };
    let mut table = preset.agent.clone();
    if preset.algo == "bc" {
        // Behaviour cloning reads its demonstrations when built: record them from the
        // shipped expert the preset names in its header comment.
        let expert = text
            .lines()
            .find_map(|l| l.split_whitespace().find(|w| w.starts_with("models/")))
            .unwrap_or_else(|| panic!("{name} names no expert"));
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut expert = load(&root.join(expert), device).unwrap();
        let mut record_env = make(&preset.env).unwrap();
        let demos =
            Demonstrations::record(expert.as_mut(), record_env.as_mut(), 2, 0, false).unwrap();
        let path = std::env::temp_dir().join(format!("cinder-preset-{name}.safetensors"));
        demos.write(&path).unwrap();
        table.insert("demos".into(), path.to_string_lossy().into_owned().into());
        table.insert("demo_episodes".into(), 2.into());
    }
    let agent = build(&preset.algo, &table, None, env.as_ref(), device)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(agent.algorithm(), preset.algo, "{name}");
    assert!(preset.train.total_steps > 0, "{name}");
}
