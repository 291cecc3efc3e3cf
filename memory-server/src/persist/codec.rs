//! Little-endian framing shared by the snapshot and the log: a writer that appends to a
//! `Vec<u8>` and a reader that never reads past its slice (every read is checked, so arbitrary
//! bytes give an error, never a panic or an unbounded allocation), plus the binary form of one
//! [`Chunk`].

use hec_core::trajectory::Chunk;

/// Why bytes could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct DecodeError(pub String);

/// Appends little-endian values.
#[derive(Debug, Default)]
pub(crate) struct Writer {
    pub(crate) buf: Vec<u8>,
}

impl Writer {
    pub(crate) fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }
    pub(crate) fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn u64(&mut self, v: u64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub(crate) fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    // The columns go out in one copy where the machine's byte order is the files' (little
    // endian), element by element elsewhere.
    pub(crate) fn f32s(&mut self, v: &[f32]) {
        if cfg!(target_endian = "little") {
            self.buf.extend_from_slice(bytemuck::cast_slice(v));
        } else {
            self.buf.reserve(v.len() * 4);
            for x in v {
                self.f32(*x);
            }
        }
    }
    pub(crate) fn u32s(&mut self, v: &[u32]) {
        if cfg!(target_endian = "little") {
            self.buf.extend_from_slice(bytemuck::cast_slice(v));
        } else {
            for x in v {
                self.u32(*x);
            }
        }
    }
    pub(crate) fn u64s(&mut self, v: &[u64]) {
        if cfg!(target_endian = "little") {
            self.buf.extend_from_slice(bytemuck::cast_slice(v));
        } else {
            for x in v {
                self.u64(*x);
            }
        }
    }
    pub(crate) fn bytes(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.buf.extend_from_slice(v);
    }
}

/// Reads little-endian values from a slice, checking every length.
#[derive(Debug)]
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }

    pub(crate) fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], DecodeError> {
        if n > self.remaining() {
            return Err(DecodeError(format!(
                "{what}: needs {n} bytes at offset {}, only {} left",
                self.pos,
                self.remaining()
            )));
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    pub(crate) fn u8(&mut self, what: &str) -> Result<u8, DecodeError> {
        Ok(self.array::<1>(what)?[0])
    }
    pub(crate) fn u32(&mut self, what: &str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    pub(crate) fn u64(&mut self, what: &str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    pub(crate) fn f32(&mut self, what: &str) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.array(what)?))
    }

    /// A count that must fit what is left at `min_bytes` per element (so a corrupt count
    /// cannot make the caller allocate more than the input's size).
    pub(crate) fn count(&mut self, min_bytes: usize, what: &str) -> Result<usize, DecodeError> {
        let n = self.u64(what)?;
        let fits = usize::try_from(n).ok().filter(|&n| {
            n.checked_mul(min_bytes.max(1))
                .is_some_and(|b| b <= self.remaining())
        });
        fits.ok_or_else(|| {
            DecodeError(format!(
                "{what}: count {n} does not fit the {} bytes left",
                self.remaining()
            ))
        })
    }

    pub(crate) fn f32s(&mut self, n: usize, what: &str) -> Result<Vec<f32>, DecodeError> {
        let bytes = self.take(n.checked_mul(4).ok_or_else(|| overflow(what))?, what)?;
        if cfg!(target_endian = "little") {
            // One copy (the bytes need not be aligned for f32).
            return Ok(bytemuck::pod_collect_to_vec(bytes));
        }
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    pub(crate) fn u32s(&mut self, n: usize, what: &str) -> Result<Vec<u32>, DecodeError> {
        let bytes = self.take(n.checked_mul(4).ok_or_else(|| overflow(what))?, what)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }
    pub(crate) fn u64s(&mut self, n: usize, what: &str) -> Result<Vec<u64>, DecodeError> {
        let bytes = self.take(n.checked_mul(8).ok_or_else(|| overflow(what))?, what)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect())
    }
    pub(crate) fn bytes(&mut self, what: &str) -> Result<&'a [u8], DecodeError> {
        let n = self.count(1, what)?;
        self.take(n, what)
    }

    pub(crate) fn finish(&self, what: &str) -> Result<(), DecodeError> {
        if self.remaining() != 0 {
            return Err(DecodeError(format!(
                "{what}: {} bytes left over after the end",
                self.remaining()
            )));
        }
        Ok(())
    }
}

fn overflow(what: &str) -> DecodeError {
    DecodeError(format!("{what}: length overflows"))
}

/// Set in the `obs_dim` word of a chunk whose `next_obs` column is linked: a bitmap says which
/// steps store their s′, and every other step's s′ is the next step's s (bit for bit). A
/// trajectory's s′ is the next step's s except where an episode or an option segment was cut,
/// so this halves what a log record holds of the observations. Records written before it
/// (the bit clear) store every s′ and still read.
const LINKED_NEXT_OBS: u64 = 1 << 63;

/// Whether step `i`'s s′ is step `i + 1`'s s, bit for bit (a NaN or −0 is never rewritten).
fn next_is_following_obs(c: &Chunk, i: usize) -> bool {
    let d = c.obs_dim;
    i + 1 < c.rewards.len()
        && c.next_obs[i * d..(i + 1) * d]
            .iter()
            .zip(&c.obs[(i + 1) * d..(i + 2) * d])
            .all(|(a, b)| a.to_bits() == b.to_bits())
}

/// Appends the binary form of `c`: ids, dimensions (the `obs_dim` word flagged
/// [`LINKED_NEXT_OBS`]), the step count, then every column, the s′ column as a bitmap of the
/// steps that store theirs and those rows only.
pub(crate) fn encode_chunk(c: &Chunk, w: &mut Writer) {
    let (n, d) = (c.rewards.len(), c.obs_dim);
    w.u64(c.trajectory);
    w.u32(c.first_step);
    w.u64(c.obs_dim as u64 | LINKED_NEXT_OBS);
    w.u64(c.action_dim as u64);
    w.u64(n as u64);
    w.f32s(&c.obs);
    w.f32s(&c.actions);
    w.f32s(&c.rewards);
    let bitmap = w.buf.len();
    w.buf.resize(bitmap + n.div_ceil(8), 0);
    for i in 0..n {
        if !next_is_following_obs(c, i) {
            w.buf[bitmap + i / 8] |= 1 << (i % 8);
            w.f32s(&c.next_obs[i * d..(i + 1) * d]);
        }
    }
    w.u32s(&c.options);
    w.u32s(&c.next_options);
    w.u64s(&c.next_masks);
    w.buf.extend_from_slice(&c.flags);
    w.u64s(&c.versions);
}

/// Reads one chunk written by [`encode_chunk`]; the columns are sized from the step count and
/// the dimensions, each checked against the bytes that are there. The caller validates the
/// values (through the memory's own insert checks).
pub(crate) fn decode_chunk(r: &mut Reader<'_>) -> Result<Chunk, DecodeError> {
    let trajectory = r.u64("chunk trajectory")?;
    let first_step = r.u32("chunk first_step")?;
    let obs_word = r.u64("chunk obs_dim")?;
    let (obs_dim, linked) = (obs_word & !LINKED_NEXT_OBS, obs_word & LINKED_NEXT_OBS != 0);
    let action_dim = r.u64("chunk action_dim")?;
    // Each step holds at least a reward, two option ids, a mask, a flag and a version.
    let steps = r.count(4 + 8 + 8 + 1 + 8, "chunk steps")?;
    let dim = |d: u64, what: &str| {
        usize::try_from(d)
            .ok()
            .and_then(|d| d.checked_mul(steps))
            .filter(|&n| n.checked_mul(4).is_some_and(|b| b <= r.remaining()))
            .ok_or_else(|| DecodeError(format!("chunk {what} {d} × {steps} steps does not fit")))
    };
    let (n_obs, n_act) = (dim(obs_dim, "obs_dim")?, dim(action_dim, "action_dim")?);
    let obs = r.f32s(n_obs, "chunk obs")?;
    let actions = r.f32s(n_act, "chunk actions")?;
    let rewards = r.f32s(steps, "chunk rewards")?;
    let next_obs = if linked {
        let d = obs_dim as usize;
        let bitmap = r.take(steps.div_ceil(8), "chunk next_obs bitmap")?;
        let stored = |i: usize| bitmap[i / 8] >> (i % 8) & 1 == 1;
        if steps > 0 && !stored(steps - 1) {
            return Err(DecodeError(
                "chunk next_obs: the last step's s′ is not stored".into(),
            ));
        }
        let rows = (0..steps).filter(|&i| stored(i)).count();
        let mut rows = r.f32s(rows * d, "chunk next_obs")?.into_iter();
        let mut next_obs = Vec::with_capacity(n_obs);
        for i in 0..steps {
            if stored(i) {
                next_obs.extend(rows.by_ref().take(d));
            } else {
                next_obs.extend_from_slice(&obs[(i + 1) * d..(i + 2) * d]);
            }
        }
        next_obs
    } else {
        r.f32s(n_obs, "chunk next_obs")?
    };
    Ok(Chunk {
        trajectory,
        first_step,
        obs_dim: obs_dim as usize,
        action_dim: action_dim as usize,
        obs,
        actions,
        rewards,
        next_obs,
        options: r.u32s(steps, "chunk options")?,
        next_options: r.u32s(steps, "chunk next_options")?,
        next_masks: r.u64s(steps, "chunk next_masks")?,
        flags: r.take(steps, "chunk flags")?.to_vec(),
        versions: r.u64s(steps, "chunk versions")?,
    })
}

/// The form written before s′ was linked (logs of magic `HECWAL01`): every column in full.
#[cfg(test)]
pub(crate) fn encode_unlinked(c: &Chunk, w: &mut Writer) {
    w.u64(c.trajectory);
    w.u32(c.first_step);
    w.u64(c.obs_dim as u64);
    w.u64(c.action_dim as u64);
    w.u64(c.rewards.len() as u64);
    w.f32s(&c.obs);
    w.f32s(&c.actions);
    w.f32s(&c.rewards);
    w.f32s(&c.next_obs);
    w.u32s(&c.options);
    w.u32s(&c.next_options);
    w.u64s(&c.next_masks);
    w.buf.extend_from_slice(&c.flags);
    w.u64s(&c.versions);
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn chunk(steps: usize, d: usize, a: usize) -> Chunk {
        let mut c = Chunk::new(7 << 48 | 3, 5, d, a);
        for t in 0..steps {
            let o: Vec<f32> = (0..d).map(|i| (t * d + i) as f32 * 0.5).collect();
            let act: Vec<f32> = (0..a).map(|i| i as f32 - 0.25).collect();
            c.push(&o, 1, &act, t as f32, &o, 2, 0b111, (t % 3) as u8, t as u64);
        }
        c
    }

    /// A chunk of one trajectory whose s′ is the next step's s except after steps in `cuts`.
    fn trajectory(steps: usize, d: usize, cuts: &[usize]) -> Chunk {
        let obs =
            |t: usize| -> Vec<f32> { (0..d).map(|i| (t * d + i) as f32 * 0.5 - 3.0).collect() };
        let mut c = Chunk::new(11, 40, d, 1);
        for t in 0..steps {
            let mut next = obs(t + 1);
            if cuts.contains(&t) {
                next[0] += 1000.0;
            }
            c.push(&obs(t), 0, &[0.5], 1.0, &next, 1, 0b11, 0, 2);
        }
        c
    }

    #[test]
    fn chunk_round_trips() {
        for c in [
            chunk(9, 3, 2),
            chunk(1, 3, 2),
            trajectory(25, 6, &[]),
            trajectory(25, 6, &[0, 7, 8, 24]),
            trajectory(1, 2, &[]),
            Chunk::new(3, 0, 4, 1),
        ] {
            let mut w = Writer::default();
            encode_chunk(&c, &mut w);
            let mut r = Reader::new(&w.buf);
            assert_eq!(decode_chunk(&mut r).unwrap(), c);
            r.finish("chunk").unwrap();
        }
    }

    #[test]
    fn a_linked_trajectory_stores_about_half_its_observations_and_bits_are_kept() {
        let d = 104;
        let c = trajectory(25, d, &[]);
        let (mut linked, mut full) = (Writer::default(), Writer::default());
        encode_chunk(&c, &mut linked);
        encode_unlinked(&c, &mut full);
        // 24 of 25 s′ rows are the next s: only the last one is stored.
        assert_eq!(full.buf.len() - linked.buf.len(), 24 * d * 4 - 4);
        // A −0 where the next s has +0 is not the same observation.
        let mut z = trajectory(3, 2, &[]);
        z.obs[2] = 0.0;
        z.next_obs[0] = -0.0;
        let mut w = Writer::default();
        encode_chunk(&z, &mut w);
        let back = decode_chunk(&mut Reader::new(&w.buf)).unwrap();
        assert_eq!(back.next_obs[0].to_bits(), (-0.0f32).to_bits());
        assert_eq!(back, z);
    }

    #[test]
    fn records_written_before_linking_still_read() {
        for c in [chunk(9, 3, 2), trajectory(25, 6, &[3])] {
            let mut w = Writer::default();
            encode_unlinked(&c, &mut w);
            let mut r = Reader::new(&w.buf);
            assert_eq!(decode_chunk(&mut r).unwrap(), c);
            r.finish("chunk").unwrap();
        }
    }

    #[test]
    fn a_bitmap_that_leaves_the_last_step_without_its_next_obs_is_refused() {
        let c = trajectory(3, 2, &[]);
        let mut w = Writer::default();
        encode_chunk(&c, &mut w);
        // The bitmap byte follows obs (3·2), actions (3) and rewards (3) after the 36-byte head.
        let at = 36 + (6 + 3 + 3) * 4;
        assert_eq!(w.buf[at], 0b100);
        w.buf[at] = 0;
        let e = decode_chunk(&mut Reader::new(&w.buf)).unwrap_err();
        assert!(e.0.contains("last step"), "{e}");
    }

    proptest! {
        /// Any prefix or any single-byte change of an encoded chunk decodes to an error or to
        /// some chunk, never a panic, and a prefix is never taken for the whole chunk.
        #[test]
        fn damaged_chunks_never_panic(steps in 1usize..20, cut in 0usize..2000, at in 0usize..2000, byte: u8) {
            let c = chunk(steps, 4, 2);
            let mut w = Writer::default();
            encode_chunk(&c, &mut w);
            let full = w.buf.len();
            let cut = cut % full;
            let mut r = Reader::new(&w.buf[..cut]);
            prop_assert!(decode_chunk(&mut r).is_err());
            let mut bytes = w.buf.clone();
            let at = at % full;
            bytes[at] ^= byte.max(1);
            let _ = decode_chunk(&mut Reader::new(&bytes));
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
            let _ = decode_chunk(&mut Reader::new(&bytes));
        }

        /// Any pattern of cut and linked steps round-trips, bit for bit.
        #[test]
        fn linked_chunks_round_trip(steps in 1usize..40, d in 1usize..9, cuts in proptest::collection::vec(0usize..40, 0..10)) {
            let c = trajectory(steps, d, &cuts);
            let mut w = Writer::default();
            encode_chunk(&c, &mut w);
            let mut r = Reader::new(&w.buf);
            prop_assert_eq!(decode_chunk(&mut r).unwrap(), c);
            prop_assert!(r.finish("chunk").is_ok());
        }
    }
}
