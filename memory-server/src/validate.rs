//! Validation of an incoming chunk against the memory's configuration: shapes first, then
//! every value of every step. The trajectory-order checks live with the trajectory index in
//! [`table`](crate::table). Nothing here touches storage.

use hec_core::trajectory::{all_options, Chunk, ALL_FLAGS, TERMINAL, TRUNCATED};

use crate::{MemoryConfig, MemoryError};

/// Dimensions, column lengths and chunk length (at most `max_chunk` steps: the config's, or
/// none for chunks acknowledged before a restart). Returns the number of steps.
pub(crate) fn check_shape(
    cfg: &MemoryConfig,
    chunk: &Chunk,
    max_chunk: usize,
) -> Result<usize, MemoryError> {
    if chunk.obs_dim != cfg.obs_dim {
        return Err(MemoryError::ObsDim {
            got: chunk.obs_dim,
            expected: cfg.obs_dim,
        });
    }
    if chunk.action_dim != cfg.action_dim {
        return Err(MemoryError::ActionDim {
            got: chunk.action_dim,
            expected: cfg.action_dim,
        });
    }
    let steps = chunk.rewards.len();
    let columns = [
        ("obs", chunk.obs.len(), cfg.obs_dim),
        ("actions", chunk.actions.len(), cfg.action_dim),
        ("next_obs", chunk.next_obs.len(), cfg.obs_dim),
        ("options", chunk.options.len(), 1),
        ("next_options", chunk.next_options.len(), 1),
        ("next_masks", chunk.next_masks.len(), 1),
        ("flags", chunk.flags.len(), 1),
        ("versions", chunk.versions.len(), 1),
    ];
    for (field, got, per_step) in columns {
        if got != steps * per_step {
            return Err(MemoryError::FieldLength {
                field,
                got,
                expected: steps * per_step,
                steps,
                per_step,
            });
        }
    }
    if steps == 0 {
        return Err(MemoryError::EmptyChunk {
            trajectory: chunk.trajectory,
        });
    }
    if steps > max_chunk {
        return Err(MemoryError::ChunkTooLong {
            len: steps,
            max_chunk,
        });
    }
    if steps > cfg.capacity {
        return Err(MemoryError::ChunkOverCapacity {
            len: steps,
            capacity: cfg.capacity,
        });
    }
    Ok(steps)
}

/// Flags, option ids, masks and finiteness of every step; the error names the first bad
/// step, in step order, and within a step the first bad field.
///
/// A chunk is first checked column by column with branch-free folds the compiler
/// vectorises; only a chunk that fails them is walked step by step to name its first error.
pub(crate) fn check_steps(cfg: &MemoryConfig, chunk: &Chunk) -> Result<(), MemoryError> {
    if steps_pass(cfg, chunk) {
        return Ok(());
    }
    first_bad_step(cfg, chunk)
}

/// True when every step passes [`first_bad_step`]'s checks (its fast path: same verdict).
fn steps_pass(cfg: &MemoryConfig, chunk: &Chunk) -> bool {
    let last = chunk.len() - 1;
    let all_flags = chunk.flags.iter().fold(0u8, |a, &f| a | f);
    let early_ends = chunk.flags[..last].iter().fold(0u8, |a, &f| a | f);
    let k_opts = cfg.num_options as u64;
    let top_option = chunk
        .options
        .iter()
        .chain(&chunk.next_options)
        .fold(0u32, |a, &o| a.max(o));
    let allowed = all_options(cfg.num_options);
    let (empty_masks, outside) = chunk.next_masks.iter().fold((0usize, 0u64), |(e, o), &m| {
        (e + usize::from(m == 0), o | (m & !allowed))
    });
    // A float is not finite exactly when its bits without the sign are above the largest
    // finite one's (a signed 32-bit compare, which every x86-64 vectorises).
    let non_finite = |v: &[f32]| {
        v.iter().fold(0u32, |acc, x| {
            acc | u32::from((x.to_bits() & 0x7fff_ffff) as i32 > f32::MAX.to_bits() as i32)
        })
    };
    all_flags & !ALL_FLAGS == 0
        && early_ends & (TERMINAL | TRUNCATED) == 0
        && u64::from(top_option) < k_opts
        && empty_masks == 0
        && outside == 0
        && non_finite(&chunk.obs)
            | non_finite(&chunk.actions)
            | non_finite(&chunk.rewards)
            | non_finite(&chunk.next_obs)
            == 0
}

/// The step-by-step check: the first bad step's error, or `Ok` when there is none.
fn first_bad_step(cfg: &MemoryConfig, chunk: &Chunk) -> Result<(), MemoryError> {
    let trajectory = chunk.trajectory;
    let at = |k: usize| chunk.first_step as u64 + k as u64;
    let last = chunk.len() - 1;
    let k_opts = cfg.num_options;
    let allowed = all_options(k_opts);
    for k in 0..chunk.len() {
        let flags = chunk.flags[k];
        if flags & !ALL_FLAGS != 0 {
            return Err(MemoryError::UnknownFlags {
                trajectory,
                step: at(k),
                flags,
                unknown: flags & !ALL_FLAGS,
            });
        }
        if k != last && flags & (TERMINAL | TRUNCATED) != 0 {
            return Err(MemoryError::EndBeforeLast {
                trajectory,
                step: at(k),
                flags,
                last: at(last),
            });
        }
        for (field, value) in [
            ("options", chunk.options[k]),
            ("next_options", chunk.next_options[k]),
        ] {
            if value as usize >= k_opts {
                return Err(MemoryError::OptionOutOfRange {
                    field,
                    trajectory,
                    step: at(k),
                    value,
                    num_options: k_opts,
                });
            }
        }
        let mask = chunk.next_masks[k];
        if mask == 0 {
            return Err(MemoryError::EmptyMask {
                trajectory,
                step: at(k),
            });
        }
        if mask & !allowed != 0 {
            return Err(MemoryError::MaskOutOfRange {
                trajectory,
                step: at(k),
                mask,
                num_options: k_opts,
            });
        }
        let floats = [
            ("obs", &chunk.obs[k * cfg.obs_dim..(k + 1) * cfg.obs_dim]),
            (
                "actions",
                &chunk.actions[k * cfg.action_dim..(k + 1) * cfg.action_dim],
            ),
            ("rewards", &chunk.rewards[k..k + 1]),
            (
                "next_obs",
                &chunk.next_obs[k * cfg.obs_dim..(k + 1) * cfg.obs_dim],
            ),
        ];
        for (field, values) in floats {
            if let Some(&value) = values.iter().find(|v| !v.is_finite()) {
                return Err(MemoryError::NonFinite {
                    field,
                    trajectory,
                    step: at(k),
                    value,
                });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use hec_core::trajectory::{OPTION_START, SWITCHED};
    use proptest::prelude::*;

    fn valid(steps: usize, obs: usize, act: usize, k: usize, seed: u64) -> Chunk {
        let mut c = Chunk::new(9, 0, obs, act);
        for t in 0..steps {
            let x = (seed as f32 + t as f32) * 0.37;
            let o: Vec<f32> = (0..obs).map(|i| x - i as f32).collect();
            let a: Vec<f32> = (0..act).map(|i| -x * i as f32).collect();
            let flags = if t % 3 == 0 { OPTION_START } else { SWITCHED };
            let opt = ((seed as usize + t) % k) as u32;
            c.push(&o, opt, &a, x.sin(), &o, opt, all_options(k), flags, 1);
        }
        c
    }

    /// One way a step can be bad, by index.
    fn spoil(c: &mut Chunk, how: usize, step: usize, k: usize) {
        let (obs, act) = (c.obs_dim, c.action_dim);
        match how {
            0 => c.flags[step] |= 1 << 6,
            1 => c.flags[step] |= TERMINAL,
            2 => c.flags[step] |= TRUNCATED,
            3 => c.options[step] = k as u32,
            4 => c.next_options[step] = u32::MAX,
            5 => c.next_masks[step] = 0,
            6 => c.next_masks[step] |= 1 << k,
            7 => c.obs[step * obs + step % obs] = f32::NAN,
            8 => c.actions[step * act + act - 1] = f32::INFINITY,
            9 => c.rewards[step] = f32::NEG_INFINITY,
            10 => c.next_obs[step * obs] = f32::NAN,
            _ => {}
        }
    }

    proptest! {
        /// The column folds accept exactly the chunks the step-by-step check accepts: each
        /// kind of bad value at any step (a terminal flag on the last step is allowed).
        #[test]
        fn the_fast_check_agrees_with_the_step_by_step_check(
            steps in 1usize..40, obs in 1usize..9, act in 1usize..4, k in 1usize..8,
            seed in 0u64..1000, how in 0usize..13, at in 0usize..40,
        ) {
            let cfg = MemoryConfig { obs_dim: obs, action_dim: act, num_options: k, ..Default::default() };
            let mut c = valid(steps, obs, act, k, seed);
            spoil(&mut c, how, at % steps, k);
            let slow = first_bad_step(&cfg, &c);
            prop_assert_eq!(steps_pass(&cfg, &c), slow.is_ok(), "{:?}", slow);
            prop_assert_eq!(check_steps(&cfg, &c).is_ok(), slow.is_ok());
            if how <= 10 && !(how <= 2 && at % steps == steps - 1 && how != 0) {
                prop_assert!(slow.is_err(), "spoiling {} at {} passed", how, at % steps);
            }
        }
    }
}
