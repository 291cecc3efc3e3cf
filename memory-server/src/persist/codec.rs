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
    pub(crate) fn f32s(&mut self, v: &[f32]) {
        self.buf.reserve(v.len() * 4);
        for x in v {
            self.f32(*x);
        }
    }
    pub(crate) fn u32s(&mut self, v: &[u32]) {
        for x in v {
            self.u32(*x);
        }
    }
    pub(crate) fn u64s(&mut self, v: &[u64]) {
        for x in v {
            self.u64(*x);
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

/// Appends the binary form of `c`: ids, dimensions, the step count, then every column.
pub(crate) fn encode_chunk(c: &Chunk, w: &mut Writer) {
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

/// Reads one chunk written by [`encode_chunk`]; the columns are sized from the step count and
/// the dimensions, each checked against the bytes that are there. The caller validates the
/// values (through the memory's own insert checks).
pub(crate) fn decode_chunk(r: &mut Reader<'_>) -> Result<Chunk, DecodeError> {
    let trajectory = r.u64("chunk trajectory")?;
    let first_step = r.u32("chunk first_step")?;
    let obs_dim = r.u64("chunk obs_dim")?;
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
    Ok(Chunk {
        trajectory,
        first_step,
        obs_dim: obs_dim as usize,
        action_dim: action_dim as usize,
        obs: r.f32s(n_obs, "chunk obs")?,
        actions: r.f32s(n_act, "chunk actions")?,
        rewards: r.f32s(steps, "chunk rewards")?,
        next_obs: r.f32s(n_obs, "chunk next_obs")?,
        options: r.u32s(steps, "chunk options")?,
        next_options: r.u32s(steps, "chunk next_options")?,
        next_masks: r.u64s(steps, "chunk next_masks")?,
        flags: r.take(steps, "chunk flags")?.to_vec(),
        versions: r.u64s(steps, "chunk versions")?,
    })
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

    #[test]
    fn chunk_round_trips() {
        let c = chunk(9, 3, 2);
        let mut w = Writer::default();
        encode_chunk(&c, &mut w);
        let mut r = Reader::new(&w.buf);
        assert_eq!(decode_chunk(&mut r).unwrap(), c);
        r.finish("chunk").unwrap();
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
    }
}
