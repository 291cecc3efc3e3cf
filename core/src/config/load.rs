//! Loading: TOML parsed strictly (an unknown key is an error) and layered key by key over
//! the defaults of the algorithm on the environment.

use super::validate::invalid;
use super::{AlgoName, Config, ConfigError, GYM_PREFIX};

/// Overlays `over` onto `base`, table by table.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

impl Config {
    /// Parses TOML (unknown keys are errors) and validates.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(ConfigError::Parse)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration a run uses: the defaults of the algorithm (`algo` from the command
    /// line, else `algo.name` of the TOML, else OptionEM), overridden key by key by the TOML
    /// text. Unknown keys and bad values are errors that name them.
    pub fn load(algo: Option<AlgoName>, toml_text: Option<&str>) -> Result<Self, ConfigError> {
        Self::load_for(algo, None, toml_text)
    }

    /// [`Config::load`] for environment `env` (from the command line; else `env.name` of the
    /// TOML, else Four Rooms): the defaults are those of the algorithm on that environment.
    pub fn load_for(
        algo: Option<AlgoName>,
        env: Option<&str>,
        toml_text: Option<&str>,
    ) -> Result<Self, ConfigError> {
        let user: toml::Table = match toml_text {
            Some(t) => t.parse().map_err(ConfigError::Parse)?,
            None => toml::Table::new(),
        };
        let from_file = user
            .get("algo")
            .and_then(|a| a.get("name"))
            .map(|n| {
                n.as_str()
                    .ok_or_else(|| invalid("algo.name", "must be a string"))
                    .and_then(AlgoName::parse)
            })
            .transpose()?;
        let name = algo.or(from_file).unwrap_or_default();
        let env_from_file = user
            .get("env")
            .and_then(|e| e.get("name"))
            .and_then(|n| n.as_str())
            .map(str::to_string);
        let env_name = env.map(str::to_string).or(env_from_file);
        // An external environment is continuous when its spec gives an action box.
        let gym_box = user
            .get("env")
            .and_then(|e| e.get("gym"))
            .and_then(|g| g.get("low"))
            .and_then(|l| l.as_array())
            .is_some_and(|l| !l.is_empty());
        let mut base = match env_name.as_deref() {
            Some(e) if e.starts_with(GYM_PREFIX) => Self::defaults_with(name, e, gym_box),
            Some(e) => Self::defaults_for_env(name, e),
            None => Self::defaults_for(name),
        };
        if let Some(e) = env_name {
            base.env.name = e;
        }
        let mut cfg = Self::layered(&base, user)?;
        cfg.algo.name = name;
        if let Some(e) = env {
            cfg.env.name = e.to_string();
        }
        cfg.validate()?;
        Ok(cfg)
    }

    /// `toml_text` laid over `base` (not over an algorithm's defaults), validated.
    pub fn load_over(base: &Config, toml_text: &str) -> Result<Self, ConfigError> {
        let user: toml::Table = toml_text.parse().map_err(ConfigError::Parse)?;
        let cfg = Self::layered(base, user)?;
        cfg.validate()?;
        Ok(cfg)
    }

    fn layered(base: &Config, user: toml::Table) -> Result<Self, ConfigError> {
        let mut merged = toml::Table::try_from(base).map_err(ConfigError::Layer)?;
        merge(&mut merged, user);
        toml::Value::Table(merged)
            .try_into()
            .map_err(ConfigError::Parse)
    }
}
