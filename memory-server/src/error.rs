//! The one error type of the crate. Every variant names the field and the values that were
//! wrong: the gRPC layer passes the message on as `INVALID_ARGUMENT` (or `FAILED_PRECONDITION`
//! for an empty memory) unchanged.

use thiserror::Error;

/// What went wrong in the memory. A chunk that fails validation changes nothing stored.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MemoryError {
    /// A configuration field is out of range.
    #[error("memory config: `{field}` {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong with its value.
        reason: String,
    },
    /// The chunk holds no step.
    #[error("chunk for trajectory {trajectory} holds no step")]
    EmptyChunk {
        /// Trajectory id.
        trajectory: u64,
    },
    /// `obs_dim` differs from the memory's.
    #[error("chunk `obs_dim` is {got}, the memory stores observations of {expected}")]
    ObsDim {
        /// The chunk's value.
        got: usize,
        /// The memory's value.
        expected: usize,
    },
    /// `action_dim` differs from the memory's.
    #[error("chunk `action_dim` is {got}, the memory stores actions of {expected}")]
    ActionDim {
        /// The chunk's value.
        got: usize,
        /// The memory's value.
        expected: usize,
    },
    /// A column has the wrong number of values for the chunk's length.
    #[error(
        "chunk `{field}` holds {got} values, expected {expected} ({steps} steps × {per_step})"
    )]
    FieldLength {
        /// The column.
        field: &'static str,
        /// Values present.
        got: usize,
        /// Values required.
        expected: usize,
        /// Steps in the chunk (the length of `rewards`).
        steps: usize,
        /// Values per step.
        per_step: usize,
    },
    /// The chunk is longer than one message may be.
    #[error("chunk of {len} steps is longer than `max_chunk` = {max_chunk}")]
    ChunkTooLong {
        /// Steps in the chunk.
        len: usize,
        /// The limit.
        max_chunk: usize,
    },
    /// The chunk is longer than the whole memory.
    #[error("chunk of {len} steps does not fit the memory's `capacity` = {capacity}")]
    ChunkOverCapacity {
        /// Steps in the chunk.
        len: usize,
        /// The memory's capacity.
        capacity: usize,
    },
    /// A float is NaN or infinite.
    #[error("chunk `{field}` holds the non-finite value {value} at step {step} of trajectory {trajectory}")]
    NonFinite {
        /// The column.
        field: &'static str,
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory.
        step: u64,
        /// The value.
        value: f32,
    },
    /// An option id is not below `num_options`.
    #[error("chunk `{field}` is {value} at step {step} of trajectory {trajectory}, but there are {num_options} options")]
    OptionOutOfRange {
        /// `options` or `next_options`.
        field: &'static str,
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory.
        step: u64,
        /// The option id.
        value: u32,
        /// K.
        num_options: usize,
    },
    /// A next-option mask allows no option.
    #[error(
        "chunk `next_masks` is 0 at step {step} of trajectory {trajectory}: no option available"
    )]
    EmptyMask {
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory.
        step: u64,
    },
    /// A next-option mask has bits at or above `num_options`.
    #[error("chunk `next_masks` is {mask:#x} at step {step} of trajectory {trajectory}, but there are {num_options} options")]
    MaskOutOfRange {
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory.
        step: u64,
        /// The mask.
        mask: u64,
        /// K.
        num_options: usize,
    },
    /// A flag byte has bits with no meaning.
    #[error("chunk `flags` is {flags:#04x} at step {step} of trajectory {trajectory}: unknown bits {unknown:#04x}")]
    UnknownFlags {
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory.
        step: u64,
        /// The flag byte.
        flags: u8,
        /// The bits without a meaning.
        unknown: u8,
    },
    /// TERMINAL or TRUNCATED on a step that is not the chunk's last.
    #[error("chunk `flags` ends trajectory {trajectory} at step {step} ({flags:#04x}), but the chunk goes on to step {last}")]
    EndBeforeLast {
        /// Trajectory id.
        trajectory: u64,
        /// Step index in the trajectory of the ending step.
        step: u64,
        /// Its flag byte.
        flags: u8,
        /// Step index of the chunk's last step.
        last: u64,
    },
    /// `first_step` is not the step the memory expects next (a gap, a replay, a reorder).
    #[error("chunk `first_step` is {first_step} for trajectory {trajectory}, the memory expects step {expected}")]
    OutOfOrder {
        /// Trajectory id.
        trajectory: u64,
        /// The chunk's value.
        first_step: u32,
        /// The next step the memory expects.
        expected: u32,
    },
    /// A trajectory the memory does not know continues at a step other than 0.
    #[error("chunk `first_step` is {first_step} for trajectory {trajectory}, which the memory does not know (a new trajectory starts at step 0)")]
    UnknownTrajectory {
        /// Trajectory id.
        trajectory: u64,
        /// The chunk's value.
        first_step: u32,
    },
    /// The trajectory already ended (a TERMINAL or TRUNCATED step was stored).
    #[error("chunk for trajectory {trajectory} at step {first_step}, which already ended at step {ended_at}")]
    TrajectoryFinished {
        /// Trajectory id.
        trajectory: u64,
        /// The chunk's value.
        first_step: u32,
        /// Step index of the step that ended it.
        ended_at: u32,
    },
    /// The step indices would not fit in 32 bits.
    #[error("chunk of {len} steps from step {first_step} overflows the step index of trajectory {trajectory}")]
    StepOverflow {
        /// Trajectory id.
        trajectory: u64,
        /// The chunk's value.
        first_step: u32,
        /// Steps in the chunk.
        len: usize,
    },
    /// Sampling from a memory that holds nothing.
    #[error("cannot sample {requested} transitions: the memory is empty")]
    EmptyMemory {
        /// Transitions asked for.
        requested: usize,
    },
}
