//! Validation: every field checked at start, the error naming the first bad one.

use super::{AlgoName, Config, ConfigError, GymSpec, TerminationData, GYM_PREFIX};
use crate::env::ENV_NAMES;

pub(super) fn invalid(field: &'static str, problem: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        field,
        problem: problem.into(),
    }
}

fn positive(field: &'static str, v: f32) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            field,
            format!("must be a positive number, got {v}"),
        ))
    }
}

fn non_negative(field: &'static str, v: f32) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be ≥ 0, got {v}")))
    }
}

fn probability(field: &'static str, v: f32) -> Result<(), ConfigError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(invalid(field, format!("must lie in [0, 1], got {v}")))
    }
}

/// The longest `train.publish_interval_ms`: actors a minute behind learn little.
pub(super) const MAX_PUBLISH_INTERVAL_MS: u64 = 60_000;

fn at_least_one(field: &'static str, v: usize) -> Result<(), ConfigError> {
    if v >= 1 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be at least 1, got {v}")))
    }
}

impl GymSpec {
    fn validate(&self) -> Result<(), ConfigError> {
        at_least_one("env.gym.obs_dim", self.obs_dim)?;
        at_least_one("env.gym.max_steps", self.max_steps)?;
        if self.low.is_empty() && self.high.is_empty() {
            if self.actions < 2 {
                return Err(invalid(
                    "env.gym.actions",
                    format!(
                        "a discrete space needs at least 2 actions, got {} (or give low and high for a box)",
                        self.actions
                    ),
                ));
            }
            return Ok(());
        }
        if self.actions != 0 {
            return Err(invalid(
                "env.gym.actions",
                "must be 0 (or left out) for a continuous box with low and high",
            ));
        }
        if self.low.len() != self.high.len() {
            return Err(invalid(
                "env.gym.high",
                format!(
                    "low has {} dimensions, high {}",
                    self.low.len(),
                    self.high.len()
                ),
            ));
        }
        for (d, (l, h)) in self.low.iter().zip(&self.high).enumerate() {
            if !(l.is_finite() && h.is_finite() && h > l) {
                return Err(invalid(
                    "env.gym.low",
                    format!("dimension {d}: need finite low < high, got [{l}, {h}]"),
                ));
            }
        }
        Ok(())
    }
}

impl Config {
    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let external = self.env.name.strip_prefix(GYM_PREFIX);
        match external {
            Some("") => {
                return Err(invalid(
                    "env.name",
                    "`gym:` needs an environment id after it",
                ))
            }
            Some(_) => self.env.gym.validate()?,
            None if !ENV_NAMES.contains(&self.env.name.as_str()) => {
                return Err(invalid(
                    "env.name",
                    format!(
                        "unknown environment `{}` (expected one of: {}, or gym:<Gymnasium id> with an [env.gym] spec)",
                        self.env.name,
                        ENV_NAMES.join(", ")
                    ),
                ));
            }
            None => {}
        }
        let fr = &self.env.four_rooms;
        probability("env.four_rooms.slip", fr.slip)?;
        probability("env.four_rooms.slip_after_switch", fr.slip_after_switch)?;
        if fr.goal >= crate::env::four_rooms_cells() {
            return Err(invalid(
                "env.four_rooms.goal",
                format!("must be a cell number below 104, got {}", fr.goal),
            ));
        }
        at_least_one("env.four_rooms.max_steps", fr.max_steps)?;
        let a = &self.algo;
        let continuous = self.continuous();
        if matches!(a.name, AlgoName::Gem | AlgoName::Td3) && !continuous {
            return Err(invalid(
                "algo.name",
                format!(
                    "{} is for continuous actions; env `{}` has discrete ones",
                    a.name, self.env.name
                ),
            ));
        }
        if a.name == AlgoName::Ac && continuous {
            return Err(invalid(
                "algo.name",
                format!(
                    "ac is for discrete actions; env `{}` has continuous ones (try td3)",
                    self.env.name
                ),
            ));
        }
        if continuous && a.eta > 0.0 && a.eta_values {
            return Err(invalid(
                "algo.eta_values",
                "with continuous actions η applies to the policy gradient and the terminations \
                 only (the value nets regress on the sampled option)",
            ));
        }
        if a.termination_data == TerminationData::Recent
            && !(a.name.has_options() && a.name.samples(continuous))
        {
            return Err(invalid(
                "algo.termination_data",
                format!(
                    "`recent` is for learners that train terminations from replay (optionem; \
                     oc and moc on continuous actions); {} {}",
                    a.name,
                    if a.name.has_options() {
                        "on discrete actions already learns online from the newest transitions"
                    } else {
                        "has no terminations"
                    }
                ),
            ));
        }
        if self.env.fixed_options && continuous {
            return Err(invalid(
                "env.fixed_options",
                "fixed options exist for four-rooms only",
            ));
        }
        if self.env.fixed_options && external.is_some() {
            return Err(invalid(
                "env.fixed_options",
                "fixed options exist for four-rooms only",
            ));
        }
        non_negative("algo.exploration_noise", a.exploration_noise)?;
        non_negative("algo.target_noise", a.target_noise)?;
        non_negative("algo.target_noise_clip", a.target_noise_clip)?;
        at_least_one("env.point_maze.max_steps", self.env.point_maze.max_steps)?;
        self.env
            .tracking
            .validate()
            .map_err(|e| invalid("env.tracking", e))?;
        if self.env.point_maze.walls > crate::env::point_maze::MAX_WALLS {
            return Err(invalid(
                "env.point_maze.walls",
                format!(
                    "the arena takes at most {} walls, got {}",
                    crate::env::point_maze::MAX_WALLS,
                    self.env.point_maze.walls
                ),
            ));
        }
        at_least_one("algo.options", a.options)?;
        if a.options > 64 {
            return Err(invalid(
                "algo.options",
                format!("at most 64 options, got {}", a.options),
            ));
        }
        if self.env.fixed_options && a.options != 4 {
            return Err(invalid(
                "algo.options",
                format!("the fixed hallway options are 4, got {}", a.options),
            ));
        }
        if !(a.gamma > 0.0 && a.gamma < 1.0) {
            return Err(invalid(
                "algo.gamma",
                format!("must lie in (0, 1), got {}", a.gamma),
            ));
        }
        if let Some(&w) = a.hidden.iter().find(|&&w| w == 0) {
            return Err(invalid(
                "algo.hidden",
                format!("layer widths must be at least 1, got {w}"),
            ));
        }
        positive("algo.lr_value", a.lr_value)?;
        positive("algo.lr_policy", a.lr_policy)?;
        positive("algo.lr_termination", a.lr_termination)?;
        probability("algo.option_epsilon", a.option_epsilon)?;
        non_negative("algo.entropy", a.entropy)?;
        non_negative("algo.deliberation_cost", a.deliberation_cost)?;
        probability("algo.eta", a.eta)?;
        if !a.termination_bias.is_finite() {
            return Err(invalid(
                "algo.termination_bias",
                format!("must be a finite number, got {}", a.termination_bias),
            ));
        }
        at_least_one("algo.termination_window", a.termination_window)?;
        positive("algo.temperature", a.temperature)?;
        non_negative("algo.grad_clip", a.grad_clip)?;
        at_least_one("algo.batch_size", a.batch_size)?;
        at_least_one("algo.policy_every", a.policy_every)?;
        at_least_one("algo.termination_every", a.termination_every)?;
        at_least_one("algo.replan_every", a.replan_every)?;
        if !(a.tau > 0.0 && a.tau <= 1.0) {
            return Err(invalid(
                "algo.tau",
                format!("must lie in (0, 1], got {}", a.tau),
            ));
        }
        if !(0.0..=1.0).contains(&a.planner_lambda) {
            return Err(invalid(
                "algo.planner_lambda",
                format!("must lie in [0, 1], got {}", a.planner_lambda),
            ));
        }
        let t = &self.train;
        at_least_one("train.episodes", t.episodes)?;
        at_least_one("train.memory_capacity", t.memory_capacity)?;
        if t.memory_capacity < a.batch_size {
            return Err(invalid(
                "train.memory_capacity",
                format!(
                    "must hold at least one batch ({}), got {}",
                    a.batch_size, t.memory_capacity
                ),
            ));
        }
        positive("train.updates_per_step", t.updates_per_step)?;
        at_least_one("train.publish_every", t.publish_every)?;
        if t.publish_interval_ms > MAX_PUBLISH_INTERVAL_MS {
            return Err(invalid(
                "train.publish_interval_ms",
                format!(
                    "must be at most {MAX_PUBLISH_INTERVAL_MS} (a minute; 0 for no time bound), got {}",
                    t.publish_interval_ms
                ),
            ));
        }
        at_least_one("train.chunk_len", t.chunk_len)?;
        at_least_one("memory.replan_slice", self.memory.replan_slice)?;
        if t.chunk_len > t.memory_capacity {
            return Err(invalid(
                "train.chunk_len",
                format!("must not exceed train.memory_capacity, got {}", t.chunk_len),
            ));
        }
        Ok(())
    }
}
