//! The append-only log of acknowledged chunks: a header (magic, generation), then records of
//! `length u32 | crc32(length) u32 | crc32(chunk) u32 | chunk`. A record is written before its
//! chunk is acknowledged. The length has its own checksum so that a damaged length cannot pass
//! for a record cut short by a crash: a crash leaves a prefix of a good record (or, after a
//! power loss, zeros), anything else is corruption. Past a damaged record the reader
//! resynchronises at the next offset where a whole record passes both checksums and decodes,
//! so damage costs the damaged records only; a damaged magic number costs nothing when the
//! generation and the records read.

use super::codec::{decode_chunk, encode_chunk, DecodeError, Reader, Writer};
use hec_core::trajectory::Chunk;

/// First eight bytes of every log file this version writes (its records link s′ to the next
/// step's s, see `codec::encode_chunk`).
pub(crate) const WAL_MAGIC: &[u8; 8] = b"HECWAL02";
/// The magic of the logs written before: their records store every s′, and still read.
const WAL_MAGIC_V1: &[u8; 8] = b"HECWAL01";

fn known_magic(m: &[u8]) -> bool {
    m == WAL_MAGIC || m == WAL_MAGIC_V1
}
/// Magic and generation.
pub(crate) const WAL_HEADER: usize = 16;

/// The header of the log of generation `gen`.
pub(crate) fn header(gen: u64) -> Vec<u8> {
    let mut w = Writer::default();
    w.buf.extend_from_slice(WAL_MAGIC);
    w.u64(gen);
    w.buf
}

/// Appends one record holding `chunk` to `w`.
pub(crate) fn encode_record(chunk: &Chunk, w: &mut Writer) {
    let start = w.buf.len();
    w.buf.extend_from_slice(&[0; RECORD_HEADER]);
    encode_chunk(chunk, w);
    let len = ((w.buf.len() - start - RECORD_HEADER) as u32).to_le_bytes();
    let crc = crc32fast::hash(&w.buf[start + RECORD_HEADER..]);
    w.buf[start..start + 4].copy_from_slice(&len);
    w.buf[start + 4..start + 8].copy_from_slice(&crc32fast::hash(&len).to_le_bytes());
    w.buf[start + 8..start + 12].copy_from_slice(&crc.to_le_bytes());
}

/// Length, its checksum, the chunk's checksum.
const RECORD_HEADER: usize = 12;

/// Why reading a log stopped before its end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Stop {
    /// The log ends in a prefix of a record, or in zeros (a write the crash interrupted:
    /// never acknowledged).
    TornTail {
        /// Offset of the incomplete record.
        offset: usize,
    },
    /// A record fails a checksum or does not decode.
    Corrupt {
        /// Offset of the bad record.
        offset: usize,
        /// What is wrong.
        reason: String,
    },
}

/// A damaged stretch of a log that the reader skipped, resynchronising after it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Damage {
    /// Offset of the first bad byte (the start of the record that failed).
    pub(crate) offset: usize,
    /// Bytes skipped up to the next good record.
    pub(crate) bytes: usize,
    /// What was wrong with the first record.
    pub(crate) reason: String,
}

/// What a log file holds.
#[derive(Debug, Default)]
pub(crate) struct WalContents {
    /// The chunks of every good record, in order.
    pub(crate) chunks: Vec<Chunk>,
    /// Bytes up to the end of the last good record.
    pub(crate) good_len: usize,
    /// Why reading stopped before the end, if it did.
    pub(crate) stop: Option<Stop>,
    /// Damaged stretches skipped before the last good record (each lost whatever records it
    /// held).
    pub(crate) damaged: Vec<Damage>,
    /// The magic number was damaged (the generation and the records read).
    pub(crate) header_damaged: bool,
}

/// The length of the whole good record (header and chunk) starting at `rest`, if one does.
fn record_at(rest: &[u8]) -> Result<(usize, Chunk), &'static str> {
    if rest.len() < RECORD_HEADER {
        return Err("short");
    }
    let word = |i: usize| u32::from_le_bytes(rest[i..i + 4].try_into().expect("4 bytes"));
    if crc32fast::hash(&rest[..4]) != word(4) {
        return Err("the record length fails its checksum");
    }
    let len = word(0) as usize;
    if rest.len() - RECORD_HEADER < len {
        return Err("short");
    }
    let payload = &rest[RECORD_HEADER..RECORD_HEADER + len];
    if crc32fast::hash(payload) != word(8) {
        return Err("the record fails its checksum");
    }
    let mut r = Reader::new(payload);
    match decode_chunk(&mut r).and_then(|c| r.finish("log record").map(|_| c)) {
        Ok(c) => Ok((RECORD_HEADER + len, c)),
        Err(_) => Err("the record does not decode"),
    }
}

/// Reads a whole log file of generation `gen`. A wrong generation, or a file too short or
/// too damaged to be a log, is an error; damaged records are skipped (see [`Damage`]), and a
/// record cut short at the end is a torn tail (see [`Stop`]).
pub(crate) fn read(bytes: &[u8], gen: u64) -> Result<WalContents, DecodeError> {
    if bytes.len() < WAL_HEADER {
        return Err(DecodeError(
            "not a hec log file (shorter than its header)".into(),
        ));
    }
    let file_gen = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    if file_gen != gen {
        let what = if known_magic(&bytes[..8]) {
            format!("log header says generation {file_gen}, its name says {gen}")
        } else {
            "not a hec log file (bad magic)".to_string()
        };
        return Err(DecodeError(what));
    }
    let mut out = WalContents {
        good_len: WAL_HEADER,
        header_damaged: !known_magic(&bytes[..8]),
        ..WalContents::default()
    };
    let mut pos = WAL_HEADER;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        match record_at(rest) {
            Ok((len, c)) => {
                out.chunks.push(c);
                pos += len;
                out.good_len = pos;
            }
            Err(_) if rest.iter().all(|&b| b == 0) => {
                out.stop = Some(Stop::TornTail { offset: pos });
                break;
            }
            Err("short") if good_header(rest) => {
                // A prefix of a record whose length reads: cut short by the crash.
                out.stop = Some(Stop::TornTail { offset: pos });
                break;
            }
            Err(reason) => {
                let reason = if reason == "short" {
                    "the record is cut short".to_string()
                } else {
                    reason.to_string()
                };
                match (pos + 1..bytes.len()).find(|&q| record_at(&bytes[q..]).is_ok()) {
                    Some(next) => {
                        out.damaged.push(Damage {
                            offset: pos,
                            bytes: next - pos,
                            reason,
                        });
                        pos = next;
                    }
                    None => {
                        out.stop = Some(Stop::Corrupt {
                            offset: pos,
                            reason,
                        });
                        break;
                    }
                }
            }
        }
    }
    if out.header_damaged && out.chunks.is_empty() && out.stop.is_some() {
        return Err(DecodeError("not a hec log file (bad magic)".into()));
    }
    Ok(out)
}

/// Whether `rest` starts with fewer than a header's bytes, or with a length that passes its
/// checksum (a record that only its end is missing from).
fn good_header(rest: &[u8]) -> bool {
    if rest.len() < RECORD_HEADER {
        return true;
    }
    let word = |i: usize| u32::from_le_bytes(rest[i..i + 4].try_into().expect("4 bytes"));
    crc32fast::hash(&rest[..4]) == word(4)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn chunk(id: u64, steps: usize) -> Chunk {
        let mut c = Chunk::new(id, 0, 2, 1);
        for t in 0..steps {
            c.push(
                &[t as f32, 1.0],
                0,
                &[0.5],
                1.0,
                &[t as f32 + 1.0, 1.0],
                0,
                1,
                0,
                3,
            );
        }
        c
    }

    fn log(chunks: &[Chunk]) -> Vec<u8> {
        let mut w = Writer { buf: header(4) };
        for c in chunks {
            encode_record(c, &mut w);
        }
        w.buf
    }

    #[test]
    fn a_log_written_before_linked_records_still_reads() {
        let chunks: Vec<Chunk> = (0..4).map(|i| chunk(i, 2 + i as usize)).collect();
        let mut w = Writer::default();
        w.buf.extend_from_slice(WAL_MAGIC_V1);
        w.u64(4);
        for c in &chunks {
            // A record of the old form: the same framing over an unlinked chunk.
            let start = w.buf.len();
            w.buf.extend_from_slice(&[0; RECORD_HEADER]);
            crate::persist::codec::encode_unlinked(c, &mut w);
            let len = ((w.buf.len() - start - RECORD_HEADER) as u32).to_le_bytes();
            let crc = crc32fast::hash(&w.buf[start + RECORD_HEADER..]);
            w.buf[start..start + 4].copy_from_slice(&len);
            w.buf[start + 4..start + 8].copy_from_slice(&crc32fast::hash(&len).to_le_bytes());
            w.buf[start + 8..start + 12].copy_from_slice(&crc.to_le_bytes());
        }
        let got = read(&w.buf, 4).unwrap();
        assert_eq!(got.chunks, chunks);
        assert_eq!(got.good_len, w.buf.len());
        assert!(!got.header_damaged);
        assert_eq!(got.stop, None);
    }

    #[test]
    fn reads_back_what_was_written() {
        let chunks: Vec<Chunk> = (0..5).map(|i| chunk(i, 3 + i as usize)).collect();
        let bytes = log(&chunks);
        let got = read(&bytes, 4).unwrap();
        assert_eq!(got.chunks, chunks);
        assert_eq!(got.good_len, bytes.len());
        assert_eq!(got.stop, None);
    }

    #[test]
    fn a_wrong_generation_is_an_error_and_a_damaged_magic_costs_nothing() {
        let bytes = log(&[chunk(1, 2), chunk(2, 3)]);
        assert!(read(&bytes, 5).is_err());
        let mut b = bytes.clone();
        b[0] = b'X';
        let got = read(&b, 4).unwrap();
        assert!(got.header_damaged);
        assert_eq!(got.chunks, vec![chunk(1, 2), chunk(2, 3)]);
        // Garbage behind a damaged magic is no log.
        let mut junk = header(4);
        junk[0] = b'X';
        junk.extend_from_slice(&[7; 40]);
        assert!(read(&junk, 4).is_err());
    }

    #[test]
    fn a_damaged_record_costs_that_record_only() {
        let chunks: Vec<Chunk> = (0..3).map(|i| chunk(i, 4)).collect();
        let bytes = log(&chunks);
        let first_end = log(&chunks[..1]).len();
        let last_start = log(&chunks[..2]).len();
        // A payload byte and a length byte of the middle record: skipped, the last one read.
        for at in [first_end + 20, first_end + 3] {
            let mut b = bytes.clone();
            b[at] ^= 0x40;
            let got = read(&b, 4).unwrap();
            assert_eq!(
                got.chunks,
                vec![chunks[0].clone(), chunks[2].clone()],
                "byte {at}"
            );
            assert_eq!(
                got.damaged
                    .iter()
                    .map(|d| (d.offset, d.bytes))
                    .collect::<Vec<_>>(),
                vec![(first_end, last_start - first_end)],
                "byte {at}"
            );
            assert_eq!(got.stop, None);
            assert_eq!(got.good_len, bytes.len());
        }
        // The last record damaged (not a torn write: its length is whole): corruption at
        // the end, nothing after it to resynchronise on.
        for at in [bytes.len() - 3, last_start + 2] {
            let mut b = bytes.clone();
            b[at] ^= 0x40;
            let got = read(&b, 4).unwrap();
            assert!(
                matches!(got.stop, Some(Stop::Corrupt { offset, .. }) if offset == last_start),
                "byte {at}: {:?}",
                got.stop
            );
            assert_eq!(got.chunks, chunks[..2]);
        }
    }

    #[test]
    fn four_flipped_bytes_mid_log_lose_only_the_records_they_touch() {
        let chunks: Vec<Chunk> = (0..20).map(|i| chunk(i, 5)).collect();
        let mut bytes = log(&chunks);
        let mid = bytes.len() / 2;
        for b in &mut bytes[mid..mid + 4] {
            *b ^= 0xff;
        }
        let got = read(&bytes, 4).unwrap();
        assert_eq!(got.damaged.len(), 1, "{:?}", got.damaged);
        assert_eq!(got.stop, None);
        assert_eq!(got.chunks.len(), 19, "one record held the four bytes");
        let lost: Vec<&Chunk> = chunks.iter().filter(|c| !got.chunks.contains(c)).collect();
        assert_eq!(lost.len(), 1);
    }

    #[test]
    fn a_zeroed_tail_is_a_torn_write() {
        let chunks: Vec<Chunk> = (0..2).map(|i| chunk(i, 4)).collect();
        let mut bytes = log(&chunks);
        bytes.extend_from_slice(&[0; 100]);
        let got = read(&bytes, 4).unwrap();
        assert_eq!(got.chunks, chunks);
        assert!(matches!(got.stop, Some(Stop::TornTail { .. })));
    }

    proptest! {
        /// Cut anywhere, a log gives back exactly the records wholly before the cut, and
        /// calls the rest a torn tail.
        #[test]
        fn a_cut_log_keeps_every_whole_record(n in 1usize..6, cut in 0usize..4000) {
            let chunks: Vec<Chunk> = (0..n as u64).map(|i| chunk(i, 1 + i as usize)).collect();
            let bytes = log(&chunks);
            let cut = WAL_HEADER + cut % (bytes.len() - WAL_HEADER + 1);
            let got = read(&bytes[..cut], 4).unwrap();
            let whole = (0..=n).rev().find(|&k| log(&chunks[..k]).len() <= cut).unwrap();
            prop_assert_eq!(&got.chunks[..], &chunks[..whole]);
            prop_assert_eq!(got.stop.is_some(), cut != log(&chunks[..whole]).len());
        }

        /// Any byte flipped: no panic; in the magic, every record still reads; in the
        /// generation, an error; in a record, exactly that record is lost and reported, and
        /// every other one comes back in order.
        #[test]
        fn a_flipped_byte_is_never_loaded(at in 0usize..4000, x in 1u8..=255) {
            let chunks: Vec<Chunk> = (0..4).map(|i| chunk(i, 3)).collect();
            let mut bytes = log(&chunks);
            let at = at % bytes.len();
            bytes[at] ^= x;
            match read(&bytes, 4) {
                Err(_) => prop_assert!((8..WAL_HEADER).contains(&at)),
                Ok(got) if at < 8 => {
                    prop_assert!(got.header_damaged);
                    prop_assert_eq!(&got.chunks[..], &chunks[..]);
                }
                Ok(got) => {
                    prop_assert!(at >= WAL_HEADER);
                    prop_assert_eq!(got.chunks.len(), chunks.len() - 1);
                    let lost = (0..chunks.len()).find(|&i| !got.chunks.contains(&chunks[i])).unwrap();
                    let mut kept = chunks.clone();
                    kept.remove(lost);
                    prop_assert_eq!(&got.chunks[..], &kept[..]);
                    prop_assert!(
                        !got.damaged.is_empty() || matches!(got.stop, Some(Stop::Corrupt { .. })),
                        "{:?} {:?}", got.damaged, got.stop
                    );
                }
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic(mut bytes in proptest::collection::vec(any::<u8>(), 0..600)) {
            if bytes.len() >= WAL_HEADER {
                bytes[..16].copy_from_slice(&header(4));
            }
            let _ = read(&bytes, 4);
        }
    }
}
