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

/// Flags, option ids, masks and finiteness of every step, in step order.
pub(crate) fn check_steps(cfg: &MemoryConfig, chunk: &Chunk) -> Result<(), MemoryError> {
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
