//! The append-only log of acknowledged chunks: a header (magic, generation), then records of
//! `length u32 | crc32(length) u32 | crc32(chunk) u32 | chunk`. A record is written before its
//! chunk is acknowledged; the reader stops at the first record that is incomplete or fails a
//! checksum and says which it was. The length has its own checksum so that a damaged length
//! cannot pass for a record cut short by a crash: a crash leaves a prefix of a good record
//! (or, after a power loss, zeros), anything else is corruption.

use super::codec::{decode_chunk, encode_chunk, DecodeError, Reader, Writer};
use hec_core::trajectory::Chunk;

/// First eight bytes of every log file.
pub(crate) const WAL_MAGIC: &[u8; 8] = b"HECWAL01";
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

/// What a log file holds.
#[derive(Debug, Default)]
pub(crate) struct WalContents {
    /// The chunks of every good record, in order.
    pub(crate) chunks: Vec<Chunk>,
    /// Bytes up to the end of the last good record.
    pub(crate) good_len: usize,
    /// Why reading stopped early, if it did.
    pub(crate) stop: Option<Stop>,
}

/// Reads a whole log file of generation `gen`. A bad header is an error; a bad record ends
/// the good part (see [`Stop`]).
pub(crate) fn read(bytes: &[u8], gen: u64) -> Result<WalContents, DecodeError> {
    if bytes.len() < WAL_HEADER || &bytes[..8] != WAL_MAGIC {
        return Err(DecodeError("not a hec log file (bad magic)".into()));
    }
    let file_gen = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    if file_gen != gen {
        return Err(DecodeError(format!(
            "log header says generation {file_gen}, its name says {gen}"
        )));
    }
    let mut out = WalContents {
        good_len: WAL_HEADER,
        ..WalContents::default()
    };
    let mut pos = WAL_HEADER;
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        let corrupt = |reason: &str| {
            if rest.iter().all(|&b| b == 0) {
                Stop::TornTail { offset: pos }
            } else {
                Stop::Corrupt {
                    offset: pos,
                    reason: reason.to_string(),
                }
            }
        };
        if rest.len() < RECORD_HEADER {
            out.stop = Some(Stop::TornTail { offset: pos });
            break;
        }
        let word = |i: usize| u32::from_le_bytes(rest[i..i + 4].try_into().expect("4 bytes"));
        if crc32fast::hash(&rest[..4]) != word(4) {
            out.stop = Some(corrupt("the record length fails its checksum"));
            break;
        }
        let len = word(0) as usize;
        if rest.len() - RECORD_HEADER < len {
            out.stop = Some(Stop::TornTail { offset: pos });
            break;
        }
        let payload = &rest[RECORD_HEADER..RECORD_HEADER + len];
        if crc32fast::hash(payload) != word(8) {
            out.stop = Some(corrupt("the record fails its checksum"));
            break;
        }
        let mut r = Reader::new(payload);
        match decode_chunk(&mut r).and_then(|c| r.finish("log record").map(|_| c)) {
            Ok(c) => out.chunks.push(c),
            Err(e) => {
                out.stop = Some(Stop::Corrupt {
                    offset: pos,
                    reason: e.0,
                });
                break;
            }
        }
        pos += RECORD_HEADER + len;
        out.good_len = pos;
    }
    Ok(out)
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
    fn reads_back_what_was_written() {
        let chunks: Vec<Chunk> = (0..5).map(|i| chunk(i, 3 + i as usize)).collect();
        let bytes = log(&chunks);
        let got = read(&bytes, 4).unwrap();
        assert_eq!(got.chunks, chunks);
        assert_eq!(got.good_len, bytes.len());
        assert_eq!(got.stop, None);
    }

    #[test]
    fn wrong_generation_or_magic_is_an_error() {
        let bytes = log(&[chunk(1, 2)]);
        assert!(read(&bytes, 5).is_err());
        let mut b = bytes.clone();
        b[0] = b'X';
        assert!(read(&b, 4).is_err());
    }

    #[test]
    fn a_damaged_record_is_corruption_wherever_it_is() {
        let chunks: Vec<Chunk> = (0..3).map(|i| chunk(i, 4)).collect();
        let bytes = log(&chunks);
        let first_end = log(&chunks[..1]).len();
        let last_start = log(&chunks[..2]).len();
        // A payload byte, a length byte (made larger than the file: not a torn write).
        for at in [
            first_end + 20,
            first_end + 3,
            bytes.len() - 3,
            last_start + 2,
        ] {
            let mut b = bytes.clone();
            b[at] ^= 0x40;
            let got = read(&b, 4).unwrap();
            assert!(
                matches!(got.stop, Some(Stop::Corrupt { .. })),
                "byte {at}: {:?}",
                got.stop
            );
            assert!(got.chunks.len() < 3);
            assert_eq!(got.chunks, chunks[..got.chunks.len()]);
        }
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

        /// Any byte flipped: no panic, never more chunks than were written, every chunk
        /// returned is one that was written, in order, and the change is called corruption.
        #[test]
        fn a_flipped_byte_is_never_loaded(at in 0usize..4000, x in 1u8..=255) {
            let chunks: Vec<Chunk> = (0..4).map(|i| chunk(i, 3)).collect();
            let mut bytes = log(&chunks);
            let at = at % bytes.len();
            bytes[at] ^= x;
            if let Ok(got) = read(&bytes, 4) {
                prop_assert!(at >= WAL_HEADER);
                prop_assert!(got.chunks.len() < chunks.len());
                prop_assert_eq!(&got.chunks[..], &chunks[..got.chunks.len()]);
                prop_assert!(matches!(got.stop, Some(Stop::Corrupt { .. })), "{:?}", got.stop);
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
