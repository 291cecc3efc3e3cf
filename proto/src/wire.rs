//! A direct decoder of `hec.v1.Chunk`: from the protobuf encoding in a borrowed buffer (a
//! shared-memory request) straight into the core [`Chunk`], one copy per column.
//!
//! Decoding a borrowed buffer with prost and then converting ([`Chunk::try_from`]) copies every
//! float column twice: prost copies each `bytes` field out of the buffer, and the conversion
//! copies those bytes again into `Vec<f32>`. (Over gRPC the float fields are `Bytes` slices of
//! the received buffer, so there the conversion is already the only copy.) Here the float
//! columns go from the buffer into their `Vec<f32>` at once, and packed varints whose values
//! all fit in one byte (options, masks of up to seven options) are widened without a decoding
//! loop.
//!
//! It accepts exactly what prost's decoder followed by the conversion accepts, and gives the
//! same chunk: the last occurrence of a singular field wins, repeated numbers may come packed
//! or one by one and accumulate, unknown fields (groups included) are skipped, a known field
//! with the wrong wire type is refused. A property test holds it to prost on random and on
//! corrupted encodings.

use crate::{f32s, WireError};
use hec_core::trajectory::Chunk;

/// Nesting of unknown groups that is refused (prost's recursion limit).
const MAX_DEPTH: u32 = 100;

const VARINT: u64 = 0;
const FIXED64: u64 = 1;
const LEN: u64 = 2;
const START_GROUP: u64 = 3;
const END_GROUP: u64 = 4;
const FIXED32: u64 = 5;

struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

fn fail(what: impl std::fmt::Display) -> WireError {
    WireError(what.to_string())
}

impl<'a> Reader<'a> {
    fn done(&self) -> bool {
        self.pos >= self.buf.len()
    }

    /// One varint (at most ten bytes, the tenth at most 1, as prost reads them).
    fn varint(&mut self) -> Result<u64, WireError> {
        let rest = &self.buf[self.pos..];
        if let Some(&b) = rest.first() {
            if b < 0x80 {
                self.pos += 1;
                return Ok(u64::from(b));
            }
        }
        let mut v = 0u64;
        for (i, &b) in rest.iter().take(10).enumerate() {
            if i == 9 && b > 1 {
                return Err(fail("invalid varint"));
            }
            v |= u64::from(b & 0x7f) << (7 * i);
            if b < 0x80 {
                self.pos += i + 1;
                return Ok(v);
            }
        }
        Err(fail(if rest.len() < 10 {
            "buffer underflow"
        } else {
            "invalid varint"
        }))
    }

    fn bytes(&mut self, n: u64) -> Result<&'a [u8], WireError> {
        let left = (self.buf.len() - self.pos) as u64;
        if n > left {
            return Err(fail("buffer underflow"));
        }
        let s = &self.buf[self.pos..self.pos + n as usize];
        self.pos += n as usize;
        Ok(s)
    }

    fn delimited(&mut self) -> Result<&'a [u8], WireError> {
        let n = self.varint()?;
        self.bytes(n)
    }

    /// A field key: (tag, wire type).
    fn key(&mut self) -> Result<(u32, u64), WireError> {
        let key = self.varint()?;
        if key > u64::from(u32::MAX) {
            return Err(fail(format!("invalid key value: {key}")));
        }
        let wire = key & 7;
        if wire > FIXED32 {
            return Err(fail(format!("invalid wire type value: {wire}")));
        }
        let tag = (key >> 3) as u32;
        if tag == 0 {
            return Err(fail("invalid tag value: 0"));
        }
        Ok((tag, wire))
    }

    /// Skips the value of an unknown field of `tag` with `wire` type (a group up to its end).
    fn skip(&mut self, tag: u32, wire: u64, depth: u32) -> Result<(), WireError> {
        match wire {
            VARINT => self.varint().map(drop),
            FIXED64 => self.bytes(8).map(drop),
            LEN => self.delimited().map(drop),
            FIXED32 => self.bytes(4).map(drop),
            START_GROUP => {
                if depth >= MAX_DEPTH {
                    return Err(fail("recursion limit reached"));
                }
                loop {
                    if self.done() {
                        return Err(fail("buffer underflow"));
                    }
                    let (t, w) = self.key()?;
                    if w == END_GROUP {
                        if t != tag {
                            return Err(fail("unexpected end group tag"));
                        }
                        return Ok(());
                    }
                    self.skip(t, w, depth + 1)?;
                }
            }
            _ => Err(fail("unexpected end group tag")),
        }
    }
}

/// Appends the varints of a packed field to `out`, narrowed by `narrow` (prost reads a
/// `uint32` as a 64-bit varint and keeps its low 32 bits).
fn packed<T>(bytes: &[u8], out: &mut Vec<T>, narrow: impl Fn(u64) -> T) -> Result<(), WireError> {
    if bytes.iter().all(|&b| b < 0x80) {
        // Every value is one byte: a widening copy.
        out.extend(bytes.iter().map(|&b| narrow(u64::from(b))));
        return Ok(());
    }
    let mut r = Reader { buf: bytes, pos: 0 };
    while !r.done() {
        out.push(narrow(r.varint()?));
    }
    Ok(())
}

fn expect(name: &str, tag: u32, wire: u64, want: u64) -> Result<(), WireError> {
    if wire == want {
        Ok(())
    } else {
        Err(fail(format!(
            "Chunk.{name} (field {tag}): invalid wire type: {wire} (expected {want})"
        )))
    }
}

/// Decodes the protobuf encoding of a `hec.v1.Chunk` in `buf` into the core chunk: what
/// `Chunk::try_from(v1::Chunk::decode(buf)?)` gives, with one copy per column. A buffer that
/// is not a `Chunk`'s encoding fails as "undecodable hec.v1.Chunk (N bytes): why"; a float
/// column that is not whole f32s fails as the conversion does.
pub fn decode_chunk(buf: &[u8]) -> Result<Chunk, WireError> {
    let undecodable = |e: WireError| {
        WireError(format!(
            "undecodable hec.v1.Chunk ({} bytes): {e}",
            buf.len()
        ))
    };
    let (mut c, [obs, actions, rewards, next_obs, flags]) = fields(buf).map_err(undecodable)?;
    c.obs = f32s(obs, "obs")?;
    c.actions = f32s(actions, "actions")?;
    c.rewards = f32s(rewards, "rewards")?;
    c.next_obs = f32s(next_obs, "next_obs")?;
    c.flags = flags.to_vec();
    Ok(c)
}

/// The chunk's scalar and varint fields, and the last occurrence of each float column and of
/// the flags (obs, actions, rewards, next_obs, flags).
fn fields(buf: &[u8]) -> Result<(Chunk, [&[u8]; 5]), WireError> {
    let mut c = Chunk::default();
    // The last occurrence of each float column and of the flags.
    let empty: &[u8] = &[];
    let (mut obs, mut actions, mut rewards, mut next_obs, mut flags) =
        (empty, empty, empty, empty, empty);
    let mut r = Reader { buf, pos: 0 };
    while !r.done() {
        let (tag, wire) = r.key()?;
        let u32s = |out: &mut Vec<u32>, r: &mut Reader<'_>, name: &str| match wire {
            LEN => packed(r.delimited()?, out, |v| v as u32),
            _ => {
                expect(name, tag, wire, VARINT)?;
                out.push(r.varint()? as u32);
                Ok(())
            }
        };
        let u64s = |out: &mut Vec<u64>, r: &mut Reader<'_>, name: &str| match wire {
            LEN => packed(r.delimited()?, out, |v| v),
            _ => {
                expect(name, tag, wire, VARINT)?;
                out.push(r.varint()?);
                Ok(())
            }
        };
        match tag {
            1 => {
                expect("trajectory", tag, wire, VARINT)?;
                c.trajectory = r.varint()?;
            }
            2 => {
                expect("first_step", tag, wire, VARINT)?;
                c.first_step = r.varint()? as u32;
            }
            3 => {
                expect("obs_dim", tag, wire, VARINT)?;
                c.obs_dim = r.varint()? as u32 as usize;
            }
            4 => {
                expect("action_dim", tag, wire, VARINT)?;
                c.action_dim = r.varint()? as u32 as usize;
            }
            5..=8 | 12 => {
                let (slot, name) = match tag {
                    5 => (&mut obs, "obs"),
                    6 => (&mut actions, "actions"),
                    7 => (&mut rewards, "rewards"),
                    8 => (&mut next_obs, "next_obs"),
                    _ => (&mut flags, "flags"),
                };
                expect(name, tag, wire, LEN)?;
                *slot = r.delimited()?;
            }
            9 => u32s(&mut c.options, &mut r, "options")?,
            10 => u32s(&mut c.next_options, &mut r, "next_options")?,
            11 => u64s(&mut c.next_masks, &mut r, "next_masks")?,
            13 => u64s(&mut c.versions, &mut r, "versions")?,
            _ => r.skip(tag, wire, 0)?,
        }
    }
    Ok((c, [obs, actions, rewards, next_obs, flags]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v1;
    use proptest::prelude::*;
    use prost::Message;

    /// What prost and the conversion make of `bytes`.
    fn reference(bytes: &[u8]) -> Result<Chunk, ()> {
        let c = v1::Chunk::decode(bytes).map_err(drop)?;
        Chunk::try_from(c).map_err(drop)
    }

    fn wire_chunk() -> impl Strategy<Value = v1::Chunk> {
        (1usize..40, 1usize..6, 1usize..4, any::<u64>(), any::<u32>()).prop_flat_map(
            |(steps, obs, act, trajectory, first_step)| {
                let floats = |n| prop::collection::vec(any::<f32>(), n);
                let small = prop_oneof![0u64..8, 0u64..200, any::<u64>()];
                (
                    floats(steps * obs),
                    floats(steps * act),
                    floats(steps),
                    floats(steps * obs),
                    prop::collection::vec(prop_oneof![0u32..8, any::<u32>()], steps),
                    prop::collection::vec(0u32..300, steps),
                    prop::collection::vec(small.clone(), steps),
                    prop::collection::vec(any::<u8>(), steps),
                    prop::collection::vec(small, steps),
                )
                    .prop_map(
                        move |(o, a, rw, no, opts, nopts, masks, flags, versions)| v1::Chunk {
                            trajectory,
                            first_step,
                            obs_dim: obs as u32,
                            action_dim: act as u32,
                            obs: crate::f32_bytes(&o).into(),
                            actions: crate::f32_bytes(&a).into(),
                            rewards: crate::f32_bytes(&rw).into(),
                            next_obs: crate::f32_bytes(&no).into(),
                            options: opts,
                            next_options: nopts,
                            next_masks: masks,
                            flags,
                            versions,
                        },
                    )
            },
        )
    }

    /// Bit-exact equality (NaNs included).
    fn same(a: &Chunk, b: &Chunk) -> bool {
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        (
            a.trajectory,
            a.first_step,
            a.obs_dim,
            a.action_dim,
            &a.options,
            &a.next_options,
            &a.next_masks,
            &a.flags,
            &a.versions,
        ) == (
            b.trajectory,
            b.first_step,
            b.obs_dim,
            b.action_dim,
            &b.options,
            &b.next_options,
            &b.next_masks,
            &b.flags,
            &b.versions,
        ) && bits(&a.obs) == bits(&b.obs)
            && bits(&a.actions) == bits(&b.actions)
            && bits(&a.rewards) == bits(&b.rewards)
            && bits(&a.next_obs) == bits(&b.next_obs)
    }

    fn agrees(bytes: &[u8]) -> Result<(), TestCaseError> {
        match (decode_chunk(bytes), reference(bytes)) {
            (Ok(a), Ok(b)) => prop_assert!(same(&a, &b), "{a:?} != {b:?}"),
            (Err(_), Err(())) => {}
            (a, b) => prop_assert!(false, "direct {a:?}, prost {b:?} on {bytes:?}"),
        }
        Ok(())
    }

    /// A field key's varint.
    fn key(tag: u32, wire: u64) -> Vec<u8> {
        let mut v = Vec::new();
        prost::encoding::encode_varint((u64::from(tag) << 3) | wire, &mut v);
        v
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]

        #[test]
        fn a_chunk_decodes_as_prost_decodes_it(c in wire_chunk()) {
            let bytes = c.encode_to_vec();
            let direct = decode_chunk(&bytes).unwrap();
            prop_assert!(same(&direct, &Chunk::try_from(c).unwrap()));
        }

        /// Corrupted encodings: a byte changed, the buffer cut short, or bytes inserted
        /// (unknown fields, groups, repeated fields, wrong wire types among them).
        #[test]
        fn a_corrupted_chunk_is_refused_or_read_as_prost_reads_it(
            c in wire_chunk(),
            at in any::<prop::sample::Index>(),
            byte in any::<u8>(),
            how in 0u8..4,
            extra in prop::collection::vec(any::<u8>(), 0..12),
        ) {
            let mut bytes = c.encode_to_vec();
            let i = at.index(bytes.len());
            match how {
                0 => bytes[i] = byte,
                1 => bytes.truncate(i),
                2 => {
                    let tail = bytes.split_off(i);
                    bytes.extend_from_slice(&extra);
                    bytes.extend_from_slice(&tail);
                }
                _ => {
                    // A well-formed field inserted between two fields: any tag, any type.
                    let tag = u32::from(byte % 16) + 1;
                    let mut field = key(tag, u64::from(extra.first().copied().unwrap_or(0) % 6));
                    field.extend_from_slice(&extra);
                    bytes = [field, bytes].concat();
                }
            }
            agrees(&bytes)?;
        }
    }

    #[test]
    fn edge_encodings_agree_with_prost() {
        let mut cases: Vec<Vec<u8>> = vec![
            vec![],
            // Unpacked repeated values, accumulating with a packed run.
            [
                key(9, 0),
                vec![3],
                key(9, 2),
                vec![2, 1, 2],
                key(9, 0),
                vec![0x80, 0x01],
            ]
            .concat(),
            // A uint32 given a 64-bit varint keeps its low bits.
            [key(2, 0), vec![0xff; 9], vec![0x01]].concat(),
            // An eleven-byte varint, a ten-byte one ending above 1.
            [key(1, 0), vec![0xff; 10], vec![0x01]].concat(),
            [key(1, 0), vec![0xff; 9], vec![0x02]].concat(),
            // The last float column wins.
            [
                key(7, 2),
                vec![4, 0, 0, 128, 63],
                key(7, 2),
                vec![4, 0, 0, 0, 64],
            ]
            .concat(),
            // A rewards field of three bytes.
            [key(7, 2), vec![3, 1, 2, 3]].concat(),
            // Groups: a nested unknown one, a mismatched end, a bare end, an unterminated one.
            [
                key(20, 3),
                key(21, 3),
                key(22, 0),
                vec![5],
                key(21, 4),
                key(20, 4),
                key(1, 0),
                vec![9],
            ]
            .concat(),
            [key(20, 3), key(21, 4)].concat(),
            key(20, 4),
            key(20, 3),
            // A known field as a group.
            [key(9, 3), key(9, 4)].concat(),
            // Tag 0, wire types 6 and 7, a key past u32.
            vec![0x00],
            vec![0x0e],
            vec![0x0f],
            vec![0x80, 0x80, 0x80, 0x80, 0x10],
            // A packed run cut inside a varint.
            [key(11, 2), vec![1, 0x80]].concat(),
        ];
        // Groups nested past the limit.
        let deep: Vec<u8> = (0..MAX_DEPTH + 1).flat_map(|_| key(20, 3)).collect();
        cases.push(deep);
        for bytes in cases {
            agrees(&bytes).unwrap();
        }
        assert_eq!(decode_chunk(&[]).unwrap(), Chunk::default());
    }
}
