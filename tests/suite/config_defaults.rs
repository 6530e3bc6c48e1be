//! Every hyperparameter struct's `Default`, as JSON (its `Debug` text where it has no serde),
//! against `tests/fixtures/config-defaults.json`. A preset or `--algo` run reads every field it does not name from these defaults, so a changed
//! default silently changes what every such preset trains: the fixture makes it a visible diff.
//! Regenerate it (when a default changes on purpose, saying why in the commit) with
//! `CINDER_WRITE_FIXTURES=1 cargo test --release --test suite config_defaults`.

use cinder::agent::actor_critic::features::UcbConfig;
use cinder::agent::finite_difference::FiniteDifferenceConfig;
use cinder::agent::irl::IrlConfig;
use cinder::agent::spede::ThompsonConfig;
use cinder::agent::*;
use cinder::config::TrainConfig;
use cinder::env::toy::TaxiConfig;
use serde_json::{Value, json};

fn defaults() -> Value {
    json!({
        "dqn": DqnConfig::default(),
        "ddpg": ActorCriticConfig::ddpg(),
        "td3": cinder::agent::td3::defaults(),

        "sac": SacConfig::default(),
        "diffsr": DiffSrConfig::default(),
        "ctrlsr/speder": CtrlSrConfig::default(),
        "spede": SpedeConfig::default(),
        "spede.thompson": ThompsonConfig::default(),
        "mulvrep": MuLvRepConfig::default(),
        "mulvrep.discrete": DiscreteHead::default(),
        "ucb": UcbConfig::default(),
        "reinforce": ReinforceConfig::default(),
        "ppo": PpoConfig::default(),
        "a2c": A2cConfig::default(),
        "bc": BcConfig::default(),
        "finite_difference": FiniteDifferenceConfig::default(),
        "qlearning": QLearningConfig::default(),
        "lqr": LqrConfig::default(),
        "irl": format!("{:?}", IrlConfig::default()),
        "powr": PowrConfig::default(),
        "random": RandomConfig::default(),
        "train": TrainConfig::default(),
        "taxi": format!("{:?}", TaxiConfig::default()),
    })
}

#[test]
fn every_config_default_matches_the_recorded_defaults() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/config-defaults.json");
    let now = defaults();
    if std::env::var_os("CINDER_WRITE_FIXTURES").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
    }
    let recorded: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let (now, recorded) = (now.as_object().unwrap(), recorded.as_object().unwrap());
    for (name, value) in now {
        assert_eq!(
            Some(value),
            recorded.get(name),
            "the defaults of `{name}` changed"
        );
    }
    assert_eq!(now.len(), recorded.len(), "a config was added or removed");
}
