//! The episodic memory table: a preallocated ring of transitions, linked into trajectories,
//! with the planned returns R¹, R² of every stored step.
//!
//! Slots are written in ring order, so the slot a write overwrites is the oldest one, and the
//! oldest stored step of a trajectory is its head (steps of a trajectory arrive in order).
//! Evicting therefore only ever cuts a trajectory at its head: the remaining suffix keeps its
//! returns, because R_t depends only on steps ≥ t, and no link ever points at an overwritten
//! slot. Insertion sequence numbers are implicit: sequence n lives in slot n mod capacity, and
//! the stored ones are the last `len`.

use std::collections::HashMap;
use std::time::Instant;

use hec_core::planning::{plan, PlanStep};
use hec_core::trajectory::{Batch, Bootstrap, BootstrapOut, Chunk, SWITCHED, TERMINAL};
use rand::Rng;

use crate::validate::{check_shape, check_steps};

mod inspect;
mod query;
mod snapshot;

use crate::{MemoryConfig, MemoryError};
pub use query::{NearTransition, TrajectorySummary};

/// "No slot": the end of a link.
const NONE: u32 = u32::MAX;

/// What one [`EpisodicMemory::insert`] did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct InsertOutcome {
    /// Trajectory id of the chunk.
    pub trajectory: u64,
    /// Insertion sequence number of the chunk's first step (for [`EpisodicMemory::recent`]).
    pub first_seq: u64,
    /// Steps written.
    pub stored: usize,
    /// Older transitions overwritten to make room.
    pub evicted: usize,
    /// Transitions whose returns were recomputed: the whole stored part of the trajectory.
    pub replanned: usize,
    /// The chunk ended the trajectory (its last step is TERMINAL or TRUNCATED).
    pub finished: bool,
}

/// What one [`EpisodicMemory::replan`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplanStats {
    /// Transitions re-evaluated and re-planned.
    pub transitions: usize,
    /// Trajectories walked.
    pub trajectories: usize,
    /// Version of the target nets used.
    pub version: u64,
    /// Seconds spent in the target nets' bootstrap calls.
    pub seconds_bootstrap: f64,
    /// Seconds spent walking trajectories (the planner itself).
    pub seconds_walk: f64,
}

/// The planning state of one stored step, as [`EpisodicMemory::planned`] reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannedStep {
    /// Step index in the trajectory.
    pub step: u32,
    /// B¹, B²: the resolved bootstrap values at s_{t+1} from the last evaluation.
    pub bootstrap: [f32; 2],
    /// R¹, R²: the planned returns.
    pub returns: [f32; 2],
    /// Oldest target-net version among the bootstraps R depends on (0: none).
    pub planned_with: u64,
}

/// Where a trajectory's stored steps are, and what the memory expects of it next.
#[derive(Clone, Copy, Debug)]
struct TrajInfo {
    /// Slot of the oldest stored step, or NONE.
    head: u32,
    /// Slot of the newest stored step, or NONE.
    tail: u32,
    /// Stored steps.
    len: u32,
    /// Step index the next chunk must start at.
    next_step: u32,
    /// A TERMINAL or TRUNCATED step was stored: no further chunk is accepted.
    finished: bool,
    /// Steps were stored since its returns were last planned (it is in `stale`).
    stale: bool,
}

/// The ring's columns, one entry (or `dim` entries) per slot.
#[derive(Debug)]
struct Slots {
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    options: Vec<u32>,
    next_options: Vec<u32>,
    next_masks: Vec<u64>,
    flags: Vec<u8>,
    versions: Vec<u64>,
    traj: Vec<u64>,
    step: Vec<u32>,
    prev: Vec<u32>,
    next: Vec<u32>,
    /// Resolved B¹, B² from the last evaluation.
    boot: Vec<[f32; 2]>,
    /// Target version of that evaluation (0: none).
    boot_version: Vec<u64>,
    /// R¹, R².
    ret: Vec<[f32; 2]>,
    /// Oldest `boot_version` over the suffix that R depends on.
    planned_with: Vec<u64>,
}

/// Reusable buffers of the planner walk and the bootstrap calls.
#[derive(Debug, Default)]
struct Scratch {
    slots: Vec<u32>,
    steps: Vec<PlanStep>,
    out: Vec<[f32; 2]>,
    boot: Vec<[f32; 2]>,
    net: BootstrapOut,
}

/// The tabular episodic memory: a ring of `capacity` transitions, stitched into trajectories
/// from interleaved chunks, each step carrying its planned twin returns.
#[derive(Debug)]
pub struct EpisodicMemory {
    cfg: MemoryConfig,
    slots: Slots,
    index: HashMap<u64, TrajInfo>,
    scratch: Scratch,
    /// Stored transitions (≤ capacity).
    len: usize,
    /// Transitions ever inserted: the next insertion sequence number.
    inserted: u64,
    /// Trajectories with at least one stored step.
    stored_trajectories: usize,
    /// Trajectories stored by [`insert_deferred`](Self::insert_deferred) whose returns wait
    /// for [`plan_stale`](Self::plan_stale).
    stale: Vec<u64>,
}

impl EpisodicMemory {
    /// An empty memory with every column allocated for `cfg.capacity` transitions. The walk's
    /// scratch grows to the longest stored trajectory and then stays.
    pub fn new(cfg: MemoryConfig) -> Result<Self, MemoryError> {
        cfg.validate()?;
        let n = cfg.capacity;
        let slots = Slots {
            obs: vec![0.0; n * cfg.obs_dim],
            actions: vec![0.0; n * cfg.action_dim],
            rewards: vec![0.0; n],
            next_obs: vec![0.0; n * cfg.obs_dim],
            options: vec![0; n],
            next_options: vec![0; n],
            next_masks: vec![0; n],
            flags: vec![0; n],
            versions: vec![0; n],
            traj: vec![0; n],
            step: vec![0; n],
            prev: vec![NONE; n],
            next: vec![NONE; n],
            boot: vec![[0.0; 2]; n],
            boot_version: vec![0; n],
            ret: vec![[0.0; 2]; n],
            planned_with: vec![0; n],
        };
        let mut scratch = Scratch::default();
        let batch = cfg.max_chunk.max(cfg.replan_batch).min(n);
        scratch.boot.reserve(batch);
        scratch.net.reset(batch, true);
        Ok(Self {
            cfg,
            slots,
            index: HashMap::new(),
            scratch,
            len: 0,
            inserted: 0,
            stored_trajectories: 0,
            stale: Vec::new(),
        })
    }

    /// The largest trajectory id with a stored step (its top 24 bits are an actor id).
    pub fn max_trajectory_id(&self) -> Option<u64> {
        self.index.keys().copied().max()
    }

    /// Validates `chunk` as a whole, then stores it after the trajectory's stored steps,
    /// evaluates its bootstraps with `targets` (zero without), and re-plans the trajectory.
    /// On error nothing is stored.
    ///
    /// # Panics
    ///
    /// If `targets` fills its output with other lengths than it was given.
    pub fn insert(
        &mut self,
        chunk: &Chunk,
        targets: Option<&mut dyn Bootstrap>,
    ) -> Result<InsertOutcome, MemoryError> {
        let next_step = self.check(chunk)?;
        Ok(self.store_checked(chunk, next_step, targets))
    }

    /// [`insert`](Self::insert) that leaves an unfinished trajectory's returns to the next
    /// [`plan_stale`](Self::plan_stale) (see [`store_deferred`](Self::store_deferred)): a
    /// server that reads the memory less often than chunks arrive plans each trajectory once
    /// per read instead of once per chunk.
    ///
    /// # Panics
    ///
    /// As [`insert`](Self::insert).
    pub fn insert_deferred(
        &mut self,
        chunk: &Chunk,
        targets: Option<&mut dyn Bootstrap>,
    ) -> Result<InsertOutcome, MemoryError> {
        let next_step = self.check(chunk)?;
        Ok(self.store_deferred(chunk, next_step, targets))
    }

    /// Runs every check [`insert`](Self::insert) runs, storing nothing: `Ok` means the insert
    /// would succeed. Returns the step the trajectory would expect next.
    pub fn check(&self, chunk: &Chunk) -> Result<u32, MemoryError> {
        self.check_limited(chunk, self.cfg.max_chunk)
    }

    /// [`insert`](Self::insert) of a chunk that was acknowledged before a restart: every
    /// check but `max_chunk`, which the restarted server may have lowered.
    pub(crate) fn insert_replayed(
        &mut self,
        chunk: &Chunk,
        targets: Option<&mut dyn Bootstrap>,
    ) -> Result<InsertOutcome, MemoryError> {
        let next_step = self.check_limited(chunk, usize::MAX)?;
        Ok(self.store_checked(chunk, next_step, targets))
    }

    fn check_limited(&self, chunk: &Chunk, max_chunk: usize) -> Result<u32, MemoryError> {
        let n = check_shape(&self.cfg, chunk, max_chunk)?;
        let id = chunk.trajectory;
        match self.index.get(&id) {
            None if chunk.first_step != 0 => {
                return Err(MemoryError::UnknownTrajectory {
                    trajectory: id,
                    first_step: chunk.first_step,
                })
            }
            Some(info) if info.finished => {
                return Err(MemoryError::TrajectoryFinished {
                    trajectory: id,
                    first_step: chunk.first_step,
                    ended_at: info.next_step - 1,
                })
            }
            Some(info) if info.next_step != chunk.first_step => {
                return Err(MemoryError::OutOfOrder {
                    trajectory: id,
                    first_step: chunk.first_step,
                    expected: info.next_step,
                })
            }
            _ => {}
        }
        let next_step = u32::try_from(n)
            .ok()
            .and_then(|n| chunk.first_step.checked_add(n))
            .ok_or(MemoryError::StepOverflow {
                trajectory: id,
                first_step: chunk.first_step,
                len: n,
            })?;
        check_steps(&self.cfg, chunk)?;
        Ok(next_step)
    }

    /// [`insert`](Self::insert) of a chunk [`check`](Self::check) passed.
    ///
    /// # Panics
    ///
    /// If `targets` fills its output with other lengths than it was given.
    pub(crate) fn store_checked(
        &mut self,
        chunk: &Chunk,
        next_step: u32,
        targets: Option<&mut dyn Bootstrap>,
    ) -> InsertOutcome {
        self.store(chunk, next_step, targets, false)
    }

    /// Stores a checked chunk and links it, then plans its trajectory, or with `defer`
    /// (unless the chunk ends it) leaves it stale for [`plan_stale`](Self::plan_stale).
    fn store(
        &mut self,
        chunk: &Chunk,
        next_step: u32,
        targets: Option<&mut dyn Bootstrap>,
        defer: bool,
    ) -> InsertOutcome {
        let n = chunk.len();
        let id = chunk.trajectory;
        // Evaluate before touching storage: a failing net leaves the memory as it was.
        let version = resolve(
            targets,
            &chunk.next_obs,
            &chunk.options,
            &chunk.next_masks,
            &chunk.flags,
            &mut self.scratch,
        );

        let first_seq = self.inserted;
        let cap = self.cfg.capacity;
        let start = (self.inserted % cap as u64) as usize;
        // The steps past the free slots overwrite the oldest ones, which follow the free
        // slots round the ring: unlinked first, oldest first.
        let free = cap - self.len;
        let evicted = n.saturating_sub(free);
        self.evict_oldest((start + free) % cap, evicted);
        self.len += n - evicted;
        // The trajectory's entry, taken out of the index while its steps are linked (the
        // evictions above may have changed or removed nothing of it: it is not finished).
        let mut info = self.index.remove(&id).unwrap_or(TrajInfo {
            head: NONE,
            tail: NONE,
            len: 0,
            next_step: 0,
            finished: false,
            stale: false,
        });
        if info.tail == NONE {
            self.stored_trajectories += 1;
        }
        // The chunk's slots run from `start` round the ring: at most two runs of the columns.
        let head_run = n.min(cap - start);
        self.write_steps(start, chunk, 0..head_run, version);
        self.write_steps(0, chunk, head_run..n, version);
        for k in 0..n {
            let slot = (start + k) % cap;
            let s = &mut self.slots;
            s.prev[slot] = info.tail;
            s.next[slot] = NONE;
            if info.tail == NONE {
                info.head = slot as u32;
            } else {
                s.next[info.tail as usize] = slot as u32;
            }
            info.tail = slot as u32;
        }
        self.inserted += n as u64;
        info.len += n as u32;
        info.next_step = next_step;
        info.finished = chunk.ends_trajectory();
        let replanned = if defer && !info.finished {
            if !info.stale {
                info.stale = true;
                self.stale.push(id);
            }
            0
        } else {
            // Planned here whole: a trajectory left stale before leaves the list.
            info.stale = false;
            walk(&mut self.slots, &mut self.scratch, info.head, &self.cfg)
        };
        self.index.insert(id, info);
        InsertOutcome {
            trajectory: id,
            first_seq,
            stored: n,
            evicted,
            replanned,
            finished: info.finished,
        }
    }

    /// [`store_checked`](Self::store_checked) that leaves the returns of an unfinished
    /// trajectory to the next [`plan_stale`](Self::plan_stale): a trajectory that arrives
    /// in many chunks is planned once per read of the memory rather than once per chunk. A
    /// chunk that ends its trajectory is planned at once.
    ///
    /// # Panics
    ///
    /// As [`store_checked`](Self::store_checked).
    pub(crate) fn store_deferred(
        &mut self,
        chunk: &Chunk,
        next_step: u32,
        targets: Option<&mut dyn Bootstrap>,
    ) -> InsertOutcome {
        self.store(chunk, next_step, targets, true)
    }

    /// Plans the returns of every trajectory [`insert_deferred`](Self::insert_deferred) left
    /// stale; returns the transitions planned. Every read of the returns (samples, recent
    /// transitions, queries, snapshots) must come after it.
    pub fn plan_stale(&mut self) -> usize {
        let mut planned = 0;
        for id in std::mem::take(&mut self.stale) {
            if let Some(info) = self.index.get_mut(&id).filter(|info| info.stale) {
                info.stale = false;
                if info.head != NONE {
                    let head = info.head;
                    planned += walk(&mut self.slots, &mut self.scratch, head, &self.cfg);
                }
            }
        }
        planned
    }

    /// True when no trajectory waits for [`plan_stale`](Self::plan_stale).
    pub fn is_planned(&self) -> bool {
        self.stale.is_empty()
    }

    /// Fills `out` (cleared first) with `n` transitions drawn uniformly, with replacement,
    /// from the stored ones.
    pub fn sample(&self, n: usize, rng: &mut impl Rng, out: &mut Batch) -> Result<(), MemoryError> {
        self.begin_sample(n, out);
        self.sample_more(n, rng, out)
    }

    /// Clears `out` and makes room for `n` transitions of this memory, for
    /// [`sample_more`](Self::sample_more) to fill in pieces.
    pub fn begin_sample(&self, n: usize, out: &mut Batch) {
        out.clear();
        self.start_batch(out, n);
    }

    /// Appends `n` transitions drawn as [`sample`](Self::sample) draws them to `out` (begun
    /// by [`begin_sample`](Self::begin_sample)).
    pub fn sample_more(
        &self,
        n: usize,
        rng: &mut impl Rng,
        out: &mut Batch,
    ) -> Result<(), MemoryError> {
        debug_assert!(self.is_planned(), "sampling returns not yet planned");
        if n > 0 && self.len == 0 {
            return Err(MemoryError::EmptyMemory { requested: n });
        }
        for _ in 0..n {
            self.push_slot(rng.gen_range(0..self.len), out);
        }
        Ok(())
    }

    /// Fills `out` (cleared first) with up to `max` transitions of insertion sequence number
    /// ≥ `cursor`, in insertion order, skipping those already evicted. Returns the cursor to
    /// pass next time: one past the last transition returned.
    pub fn recent(&self, cursor: u64, max: usize, out: &mut Batch) -> u64 {
        debug_assert!(self.is_planned(), "reading returns not yet planned");
        let oldest = self.inserted - self.len as u64;
        let start = cursor.max(oldest);
        let end = self
            .inserted
            .min(start.saturating_add(max as u64))
            .max(start);
        self.start_batch(out, (end - start) as usize);
        for seq in start..end {
            self.push_slot((seq % self.cfg.capacity as u64) as usize, out);
        }
        end
    }

    /// Re-evaluates the bootstraps of every stored transition with `targets`, in batches of
    /// `replan_batch` next states, then re-plans every trajectory once: O(stored).
    ///
    /// # Panics
    ///
    /// If `targets` fills its output with other lengths than it was given.
    pub fn replan(&mut self, targets: &mut dyn Bootstrap) -> ReplanStats {
        let started = Instant::now();
        self.rebootstrap_range(targets, 0..self.len);
        let seconds_bootstrap = started.elapsed().as_secs_f64();
        let walking = Instant::now();
        let trajectories = self.walk_all();
        ReplanStats {
            transitions: self.len,
            trajectories,
            version: targets.version(),
            seconds_bootstrap,
            seconds_walk: walking.elapsed().as_secs_f64(),
        }
    }

    /// One piece of a re-plan: the bootstraps of up to `max` stored slots from slot index
    /// `start` on, with `targets`; returns the next slot index to do (`len()` when done). The
    /// returns are not walked: [`walk_all`](Self::walk_all) does that once every piece is in.
    pub fn rebootstrap(&mut self, targets: &mut dyn Bootstrap, start: usize, max: usize) -> usize {
        let version = targets.version();
        let d = self.cfg.obs_dim;
        let end = (start + max.max(1)).min(self.len);
        if start >= end {
            return self.len;
        }
        let s = &self.slots;
        resolve(
            Some(&mut *targets),
            &s.next_obs[start * d..end * d],
            &s.options[start..end],
            &s.next_masks[start..end],
            &s.flags[start..end],
            &mut self.scratch,
        );
        self.slots.boot[start..end].copy_from_slice(&self.scratch.boot);
        self.slots.boot_version[start..end].fill(version);
        end
    }

    /// The bootstraps of the stored slots in `range`, in pieces of `replan_batch`, with
    /// `targets` (the returns are not walked).
    pub fn rebootstrap_range(
        &mut self,
        targets: &mut dyn Bootstrap,
        range: std::ops::Range<usize>,
    ) {
        let (mut at, end) = (range.start, range.end.min(self.len));
        while at < end {
            at = self.rebootstrap(targets, at, (end - at).min(self.cfg.replan_batch));
        }
    }

    /// The slot index ranges (at most two, the ring wraps) holding the transitions inserted
    /// from insertion sequence number `from` on, oldest first.
    pub fn slots_since(&self, from: u64) -> Vec<std::ops::Range<usize>> {
        let first = from.max(self.inserted - self.len as u64);
        if first >= self.inserted {
            return Vec::new();
        }
        let cap = self.cfg.capacity as u64;
        let (a, b) = ((first % cap) as usize, (self.inserted % cap) as usize);
        let mut out = Vec::with_capacity(2);
        if a < b {
            out.push(a..b);
        } else {
            out.push(a..self.cfg.capacity);
            if b > 0 {
                out.push(0..b);
            }
        }
        out
    }

    /// Re-walks every stored trajectory from its bootstraps (the planner's pass of a
    /// re-plan); returns the number walked.
    pub fn walk_all(&mut self) -> usize {
        for id in std::mem::take(&mut self.stale) {
            if let Some(info) = self.index.get_mut(&id) {
                info.stale = false;
            }
        }
        let mut trajectories = 0;
        for info in self.index.values().filter(|info| info.head != NONE) {
            walk(&mut self.slots, &mut self.scratch, info.head, &self.cfg);
            trajectories += 1;
        }
        trajectories
    }

    /// Re-walks every trajectory with a step in one of the slot index `ranges` (the walk of a
    /// rolling re-plan, whose bootstraps changed only there); returns the number walked. Each
    /// is walked once, whole, however many of its steps the ranges hold.
    pub fn walk_touched(&mut self, ranges: &[std::ops::Range<usize>]) -> usize {
        let mut heads: Vec<u32> = Vec::new();
        let mut seen: std::collections::HashSet<u64> = std::collections::HashSet::new();
        for range in ranges {
            for i in range.start..range.end.min(self.len) {
                let id = self.slots.traj[i];
                if seen.insert(id) {
                    if let Some(info) = self.index.get(&id).filter(|info| info.head != NONE) {
                        heads.push(info.head);
                    }
                }
            }
        }
        for &head in &heads {
            walk(&mut self.slots, &mut self.scratch, head, &self.cfg);
        }
        heads.len()
    }

    /// Stored transitions.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Most transitions the memory holds.
    pub fn capacity(&self) -> usize {
        self.cfg.capacity
    }

    /// True when no transition is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Trajectories with at least one stored step.
    pub fn num_trajectories(&self) -> usize {
        self.stored_trajectories
    }

    /// Trajectories the index knows: those with stored steps, plus unfinished ones whose
    /// steps were all evicted (kept so that their next chunk is accepted). Never shrinks for
    /// a trajectory whose actor stops without ending it.
    pub fn tracked_trajectories(&self) -> usize {
        self.index.len()
    }

    /// Transitions ever inserted (the next insertion sequence number).
    pub fn inserted_total(&self) -> u64 {
        self.inserted
    }

    /// The configuration the memory was made with.
    pub fn config(&self) -> &MemoryConfig {
        &self.cfg
    }

    /// Unlinks the `count` oldest stored slots, `start` on round the ring, from their
    /// trajectories before they are overwritten. The oldest slot is always a head, and a run
    /// of consecutive slots of one trajectory are its oldest steps in order: one index lookup
    /// per run.
    fn evict_oldest(&mut self, start: usize, count: usize) {
        let cap = self.cfg.capacity;
        let mut k = 0;
        while k < count {
            let s = &mut self.slots;
            let first = (start + k) % cap;
            let id = s.traj[first];
            let mut run = 1;
            while k + run < count && s.traj[(start + k + run) % cap] == id {
                run += 1;
            }
            let info = self
                .index
                .get_mut(&id)
                .expect("a stored slot's trajectory is indexed");
            debug_assert_eq!(info.head as usize, first, "the oldest slot is a head");
            let last = (start + k + run - 1) % cap;
            let successor = s.next[last];
            for j in 0..run {
                let slot = (start + k + j) % cap;
                debug_assert!(j + 1 == run || s.next[slot] as usize == (slot + 1) % cap);
                s.next[slot] = NONE;
            }
            info.head = successor;
            info.len -= run as u32;
            if successor == NONE {
                info.tail = NONE;
            } else {
                s.prev[successor as usize] = NONE;
            }
            if info.len == 0 {
                self.stored_trajectories -= 1;
                if info.finished {
                    self.index.remove(&id);
                }
            }
            k += run;
        }
    }

    /// Copies the chunk's steps `ks` into the slots from `first` on, column by column (links
    /// are set by the caller).
    fn write_steps(
        &mut self,
        first: usize,
        chunk: &Chunk,
        ks: std::ops::Range<usize>,
        version: u64,
    ) {
        let (d, a) = (self.cfg.obs_dim, self.cfg.action_dim);
        let slots = first..first + ks.len();
        let s = &mut self.slots;
        s.obs[slots.start * d..slots.end * d].copy_from_slice(&chunk.obs[ks.start * d..ks.end * d]);
        s.next_obs[slots.start * d..slots.end * d]
            .copy_from_slice(&chunk.next_obs[ks.start * d..ks.end * d]);
        s.actions[slots.start * a..slots.end * a]
            .copy_from_slice(&chunk.actions[ks.start * a..ks.end * a]);
        s.rewards[slots.clone()].copy_from_slice(&chunk.rewards[ks.clone()]);
        s.options[slots.clone()].copy_from_slice(&chunk.options[ks.clone()]);
        s.next_options[slots.clone()].copy_from_slice(&chunk.next_options[ks.clone()]);
        s.next_masks[slots.clone()].copy_from_slice(&chunk.next_masks[ks.clone()]);
        s.flags[slots.clone()].copy_from_slice(&chunk.flags[ks.clone()]);
        s.versions[slots.clone()].copy_from_slice(&chunk.versions[ks.clone()]);
        s.traj[slots.clone()].fill(chunk.trajectory);
        for (step, k) in s.step[slots.clone()].iter_mut().zip(ks.clone()) {
            *step = chunk.first_step + k as u32;
        }
        s.boot[slots.clone()].copy_from_slice(&self.scratch.boot[ks]);
        s.boot_version[slots].fill(version);
    }

    /// Slots of a trajectory from `head` on, following `next`.
    fn links(&self, head: u32) -> impl Iterator<Item = usize> + '_ {
        std::iter::successors((head != NONE).then_some(head), |&slot| {
            Some(self.slots.next[slot as usize]).filter(|&n| n != NONE)
        })
        .map(|slot| slot as usize)
    }

    fn obs_of(&self, slot: usize) -> &[f32] {
        let d = self.cfg.obs_dim;
        &self.slots.obs[slot * d..(slot + 1) * d]
    }

    fn next_obs_of(&self, slot: usize) -> &[f32] {
        let d = self.cfg.obs_dim;
        &self.slots.next_obs[slot * d..(slot + 1) * d]
    }

    fn action_of(&self, slot: usize) -> &[f32] {
        let a = self.cfg.action_dim;
        &self.slots.actions[slot * a..(slot + 1) * a]
    }

    fn start_batch(&self, out: &mut Batch, n: usize) {
        out.clear();
        out.obs_dim = self.cfg.obs_dim;
        out.action_dim = self.cfg.action_dim;
        out.obs.reserve(n * self.cfg.obs_dim);
        out.next_obs.reserve(n * self.cfg.obs_dim);
        out.actions.reserve(n * self.cfg.action_dim);
    }

    fn push_slot(&self, slot: usize, out: &mut Batch) {
        let s = &self.slots;
        out.obs.extend_from_slice(self.obs_of(slot));
        out.actions.extend_from_slice(self.action_of(slot));
        out.rewards.push(s.rewards[slot]);
        out.next_obs.extend_from_slice(self.next_obs_of(slot));
        out.options.push(s.options[slot]);
        out.next_options.push(s.next_options[slot]);
        out.next_masks.push(s.next_masks[slot]);
        out.flags.push(s.flags[slot]);
        out.r1.push(s.ret[slot][0]);
        out.r2.push(s.ret[slot][1]);
        out.planned_with.push(s.planned_with[slot]);
    }
}

/// Resolves B¹, B² of a run of steps into `scratch.boot`: zero without targets, else the
/// nets' continue/switch values mixed by β (the recorded SWITCHED bit, or the nets' β in the
/// expected-arrival ablation) and zero at terminal steps, by [`PlanStep::bootstrap`].
/// Returns the version used (0 without targets).
fn resolve(
    targets: Option<&mut dyn Bootstrap>,
    next_obs: &[f32],
    options: &[u32],
    masks: &[u64],
    flags: &[u8],
    scratch: &mut Scratch,
) -> u64 {
    let n = options.len();
    scratch.boot.clear();
    let Some(targets) = targets else {
        scratch.boot.resize(n, [0.0; 2]);
        return 0;
    };
    let with_beta = targets.wants_beta();
    let net = &mut scratch.net;
    net.reset(n, with_beta);
    targets.bootstrap(next_obs, options, masks, net);
    let lengths = [
        net.cont[0].len(),
        net.cont[1].len(),
        net.switch[0].len(),
        net.switch[1].len(),
    ];
    assert!(
        lengths.iter().all(|&l| l == n) && (!with_beta || net.beta.len() == n),
        "Bootstrap returned {lengths:?} values and {} betas for {n} next states",
        net.beta.len()
    );
    scratch.boot.extend((0..n).map(|k| {
        let beta = if with_beta {
            net.beta[k]
        } else if flags[k] & SWITCHED != 0 {
            1.0
        } else {
            0.0
        };
        let step = PlanStep {
            reward: 0.0,
            terminal: flags[k] & TERMINAL != 0,
            beta,
            cont: [net.cont[0][k], net.cont[1][k]],
            switch: [net.switch[0][k], net.switch[1][k]],
        };
        [step.bootstrap(0), step.bootstrap(1)]
    }));
    targets.version()
}

/// Re-plans the trajectory starting at `head` with the configured planner ([`plan`]), from its
/// stored bootstraps.
/// Returns the number of steps walked.
fn walk(slots: &mut Slots, scratch: &mut Scratch, head: u32, cfg: &MemoryConfig) -> usize {
    scratch.slots.clear();
    scratch.steps.clear();
    let mut slot = head;
    while slot != NONE {
        let i = slot as usize;
        scratch.slots.push(slot);
        // The bootstrap is already resolved: β = 0 makes PlanStep::bootstrap return `cont`.
        scratch.steps.push(PlanStep {
            reward: slots.rewards[i],
            terminal: slots.flags[i] & TERMINAL != 0,
            beta: 0.0,
            cont: slots.boot[i],
            switch: slots.boot[i],
        });
        slot = slots.next[i];
    }
    let n = scratch.steps.len();
    scratch.out.clear();
    scratch.out.resize(n, [0.0; 2]);
    plan(
        &scratch.steps,
        cfg.gamma,
        cfg.floor,
        cfg.planner,
        cfg.planner_lambda,
        &mut scratch.out,
    );
    let mut oldest_version = u64::MAX;
    for (&slot, r) in scratch.slots.iter().zip(&scratch.out).rev() {
        let i = slot as usize;
        oldest_version = oldest_version.min(slots.boot_version[i]);
        slots.ret[i] = *r;
        slots.planned_with[i] = oldest_version;
    }
    n
}
