//! The actor's weights as one raw little-endian `f32` sample: the iceoryx2 weight broadcast.
//!
//! Over gRPC weights travel as a protobuf `PolicyUpdate` holding safetensors bytes (any reader
//! can open them). On one host the worker needs the plain actor as fast as possible, so the
//! shared-memory sample is a fixed 56-byte header followed by the values themselves, which the
//! worker reads straight into its actor: no protobuf, no safetensors header, one pass.
//!
//! | bytes | field |
//! |---|---|
//! | 0..8 | magic `MACAACT1` (the format and its version) |
//! | 8..16 | policy version, u64 |
//! | 16..24 | environment steps of the run when published, u64 |
//! | 24..32 | wall clock of the publish, ns since the Unix epoch, u64 |
//! | 32..36 | observation values per UAV `d`, u32 |
//! | 36..40 | hidden width `h`, u32 |
//! | 40..48 | number of values `h d + h + h h + h + h + 1`, u64 |
//! | 48..56 | [`checksum`] of the values' bytes, u64 |
//! | 56.. | the values, f32 little-endian, in the order `l1.weight [h, d]`, `l1.bias`, `l2.weight [h, h]`, `l2.bias`, `out.weight [1, h]`, `out.bias` |
//!
//! All integers are little-endian. This crate checks the frame (magic, sizes, checksum); the
//! policy crate reads the values (and refuses non-finite ones).

use crate::error::TransportError;

/// The format's magic and version.
pub const MAGIC: [u8; 8] = *b"MACAACT1";
/// Bytes before the values.
pub const HEADER_BYTES: usize = 56;
/// The largest hidden width or observation size a frame may declare (far above any network
/// here; bounds the arithmetic on untrusted sizes).
pub const MAX_DIM: u32 = 1 << 16;

/// What the header says besides the sizes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ActorStamp {
    /// Policy version.
    pub version: u64,
    /// Environment steps of the run when published.
    pub env_steps: u64,
    /// Wall clock of the publish (ns since the Unix epoch).
    pub published_unix_ns: u64,
}

/// Values of an actor with `obs_dim` inputs and hidden width `hidden`.
pub fn actor_values(obs_dim: usize, hidden: usize) -> usize {
    hidden * obs_dim + hidden + hidden * hidden + hidden + hidden + 1
}

/// Bytes of the frame of such an actor.
pub fn frame_len(obs_dim: usize, hidden: usize) -> usize {
    HEADER_BYTES + 4 * actor_values(obs_dim, hidden)
}

/// A checksum of `bytes`: four interleaved multiply-rotate lanes over 8-byte words (fast
/// enough for every broadcast: it catches a torn or truncated frame, not an attacker).
pub fn checksum(bytes: &[u8]) -> u64 {
    const K: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut lanes = [
        0x243f_6a88_85a3_08d3u64,
        0x1319_8a2e_0370_7344,
        0xa409_3822_299f_31d0,
        0x082e_fa98_ec4e_6c89,
    ];
    let (blocks, tail) = bytes.as_chunks::<32>();
    for block in blocks {
        for (k, lane) in lanes.iter_mut().enumerate() {
            let mut w = [0u8; 8];
            w.copy_from_slice(&block[8 * k..8 * k + 8]);
            *lane = (*lane ^ u64::from_le_bytes(w))
                .wrapping_mul(K)
                .rotate_left(31);
        }
    }
    let mut h = bytes.len() as u64;
    for lane in lanes {
        h = (h ^ lane).wrapping_mul(K).rotate_left(27);
    }
    for &b in tail {
        h = (h ^ u64::from(b)).wrapping_mul(K);
    }
    h
}

/// Writes a frame for an actor with `obs_dim` inputs and width `hidden` into `out` (exactly
/// [`frame_len`] bytes): `write_values` fills the values' bytes, then the header and checksum
/// are written around them.
pub fn encode_into(
    stamp: ActorStamp,
    (obs_dim, hidden): (usize, usize),
    out: &mut [u8],
    write_values: impl FnOnce(&mut [u8]),
) -> Result<(), TransportError> {
    let values = actor_values(obs_dim, hidden);
    if out.len() != frame_len(obs_dim, hidden) {
        return Err(bad(format!(
            "a frame of a {obs_dim} x {hidden} actor needs {} bytes, the buffer has {}",
            frame_len(obs_dim, hidden),
            out.len()
        )));
    }
    let (dims_d, dims_h) = (dim32(obs_dim)?, dim32(hidden)?);
    let (head, body) = out.split_at_mut(HEADER_BYTES);
    write_values(body);
    head[0..8].copy_from_slice(&MAGIC);
    head[8..16].copy_from_slice(&stamp.version.to_le_bytes());
    head[16..24].copy_from_slice(&stamp.env_steps.to_le_bytes());
    head[24..32].copy_from_slice(&stamp.published_unix_ns.to_le_bytes());
    head[32..36].copy_from_slice(&dims_d.to_le_bytes());
    head[36..40].copy_from_slice(&dims_h.to_le_bytes());
    head[40..48].copy_from_slice(&(values as u64).to_le_bytes());
    head[48..56].copy_from_slice(&checksum(body).to_le_bytes());
    Ok(())
}

/// A frame read back: its stamp, sizes and the values' bytes (borrowed).
#[derive(Debug, Clone, Copy)]
pub struct ActorFrame<'a> {
    /// Version, env steps, publish time.
    pub stamp: ActorStamp,
    /// Observation values per UAV.
    pub obs_dim: usize,
    /// Hidden width.
    pub hidden: usize,
    /// The values, f32 little-endian, in the order of the module docs.
    pub values: &'a [u8],
}

/// Checks and splits a frame: the magic, sizes that agree with each other and with the
/// frame's length, and the checksum. The values themselves are read by the caller.
pub fn decode(bytes: &[u8]) -> Result<ActorFrame<'_>, TransportError> {
    if bytes.len() < HEADER_BYTES {
        return Err(bad(format!(
            "{} bytes is shorter than the {HEADER_BYTES}-byte header",
            bytes.len()
        )));
    }
    if bytes[0..8] != MAGIC {
        return Err(bad(
            "not a raw actor frame of this version (magic MACAACT1 missing): is the worker \
             from another release than the learner?"
                .to_owned(),
        ));
    }
    let u64_at = |at: usize| {
        let mut w = [0u8; 8];
        w.copy_from_slice(&bytes[at..at + 8]);
        u64::from_le_bytes(w)
    };
    let u32_at = |at: usize| {
        let mut w = [0u8; 4];
        w.copy_from_slice(&bytes[at..at + 4]);
        u32::from_le_bytes(w)
    };
    let (d, h) = (u32_at(32), u32_at(36));
    if d == 0 || h == 0 || d > MAX_DIM || h > MAX_DIM {
        return Err(bad(format!("sizes {d} x {h} out of range 1..={MAX_DIM}")));
    }
    let (obs_dim, hidden) = (d as usize, h as usize);
    let values = actor_values(obs_dim, hidden);
    if u64_at(40) != values as u64 || bytes.len() != frame_len(obs_dim, hidden) {
        return Err(bad(format!(
            "a {obs_dim} x {hidden} actor has {values} values ({} bytes framed); the frame \
             says {} values in {} bytes",
            frame_len(obs_dim, hidden),
            u64_at(40),
            bytes.len()
        )));
    }
    let body = &bytes[HEADER_BYTES..];
    if checksum(body) != u64_at(48) {
        return Err(bad("the checksum does not match the values".to_owned()));
    }
    Ok(ActorFrame {
        stamp: ActorStamp {
            version: u64_at(8),
            env_steps: u64_at(16),
            published_unix_ns: u64_at(24),
        },
        obs_dim,
        hidden,
        values: body,
    })
}

fn dim32(x: usize) -> Result<u32, TransportError> {
    u32::try_from(x)
        .ok()
        .filter(|&v| v > 0 && v <= MAX_DIM)
        .ok_or_else(|| bad(format!("size {x} out of range 1..={MAX_DIM}")))
}

fn bad(m: String) -> TransportError {
    TransportError::InvalidActor(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(d: usize, h: usize, stamp: ActorStamp) -> Vec<u8> {
        let mut out = vec![0u8; frame_len(d, h)];
        encode_into(stamp, (d, h), &mut out, |body| {
            for (k, v) in body.chunks_exact_mut(4).enumerate() {
                v.copy_from_slice(&(k as f32 * 0.5).to_le_bytes());
            }
        })
        .unwrap();
        out
    }

    #[test]
    fn sizes_by_hand() {
        // d = 3, h = 2: 6 + 2 + 4 + 2 + 2 + 1 = 17 values, 56 + 68 bytes.
        assert_eq!(actor_values(3, 2), 17);
        assert_eq!(frame_len(3, 2), 124);
    }

    #[test]
    fn a_frame_round_trips() {
        let stamp = ActorStamp {
            version: 7,
            env_steps: 123_456,
            published_unix_ns: 99,
        };
        let bytes = frame(3, 2, stamp);
        assert_eq!(&bytes[..8], b"MACAACT1");
        let f = decode(&bytes).unwrap();
        assert_eq!((f.stamp, f.obs_dim, f.hidden), (stamp, 3, 2));
        assert_eq!(f.values.len(), 68);
        assert_eq!(&f.values[4..8], &0.5f32.to_le_bytes());
    }

    #[test]
    fn damaged_frames_are_refused() {
        let good = frame(3, 2, ActorStamp::default());
        let says = |b: &[u8]| decode(b).unwrap_err().to_string();
        assert!(says(&good[..40]).contains("shorter"));
        assert!(says(&good[..good.len() - 4]).contains("17 values"));
        let mut flipped = good.clone();
        flipped[60] ^= 1;
        assert!(says(&flipped).contains("checksum"));
        let mut magic = good.clone();
        magic[7] = b'2';
        assert!(says(&magic).contains("magic"));
        // Absurd sizes never reach the arithmetic.
        let mut huge = good.clone();
        huge[32..36].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(says(&huge).contains("out of range"));
        let mut zero = good.clone();
        zero[36..40].copy_from_slice(&0u32.to_le_bytes());
        assert!(says(&zero).contains("out of range"));
        // Sizes that disagree with the count.
        let mut count = good;
        count[40..48].copy_from_slice(&18u64.to_le_bytes());
        assert!(says(&count).contains("says 18 values"));
    }

    #[test]
    fn encoding_needs_the_exact_buffer() {
        let mut short = vec![0u8; 10];
        let e = encode_into(ActorStamp::default(), (3, 2), &mut short, |_| {});
        assert!(e.unwrap_err().to_string().contains("124 bytes"));
    }

    #[test]
    fn the_checksum_sees_every_byte_and_the_length() {
        let a = vec![0u8; 100];
        let mut b = a.clone();
        for k in [0, 31, 32, 95, 99] {
            b[k] = 1;
            assert_ne!(checksum(&a), checksum(&b), "byte {k}");
            b[k] = 0;
        }
        assert_ne!(checksum(&a[..96]), checksum(&a[..97]));
    }
}
