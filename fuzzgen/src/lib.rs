//! # Hostile MAVLink input for the decode-path property tests
//!
//! One small, seeded, deterministic generator shared by the fuzz/property tests of the vehicle
//! link and the GCS face (crate `swarmctl`) and of the SITL vehicle (crate `swarm-sitl`).
//!
//! It is its own crate so that both can use it as a **dev-dependency** only: it depends on
//! nothing but `mavlink`, which both crates already need, so no release build compiles it and
//! no crate gains a dependency it would not otherwise have. Its random numbers come from a
//! SplitMix64 of its own ([`Rng`]), so a seed names one input sequence on every platform.
//!
//! A [`Generator`] turns the messages a target handles (a closure that builds one, usually with
//! hostile field values from [`Rng::f32_hostile`] and [`Rng::id`]) into datagrams of every
//! [`Kind`]: random bytes, valid MAVLink 2 and 1 frames, CRC-valid frames with overwritten
//! payload bytes (out-of-range enums, NaN bit patterns), truncated, duplicated and concatenated
//! frames, frames whose CRC was computed with a wrong CRC_EXTRA, frames with a payload longer
//! than the message, unsigned frames and frames with bad signatures (when the target signs), and
//! long garbage with frames inside. The sender header is mostly plausible, sometimes a random
//! system id (a 32-bit one now and then), and the sequence number mostly counts up.
//!
//! Signed frames carry rust-mavlink's wall-clock timestamps (signing needs them: a receiver
//! refuses a new stream older than a minute), so their bytes differ between runs; which
//! [`Kind`] each input is and what a receiver makes of it do not.

use mavlink::dialects::common::MavMessage;
use mavlink::{
    calculate_crc, MAVLinkV1MessageRaw, MAVLinkV2MessageRaw, MavHeader, Message, SigningConfig,
    SigningData,
};

/// SplitMix64: tiny, fast, and the same sequence for a seed everywhere.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    pub fn u8(&mut self) -> u8 {
        self.next_u64() as u8
    }

    pub fn u16(&mut self) -> u16 {
        self.next_u64() as u16
    }

    pub fn u32(&mut self) -> u32 {
        self.next_u64() as u32
    }

    /// Uniform in `0..n` (`n > 0`).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// True with probability `percent` / 100.
    pub fn chance(&mut self, percent: u32) -> bool {
        self.below(100) < percent as usize
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn pick<'a, T>(&mut self, xs: &'a [T]) -> &'a T {
        &xs[self.below(xs.len())]
    }

    pub fn bytes(&mut self, n: usize) -> Vec<u8> {
        (0..n).map(|_| self.u8()).collect()
    }

    /// Mostly uniform in `[lo, hi)`; one time in four a hostile value: NaN, ±inf, ±f32::MAX,
    /// ±1e30, ±0, the smallest normal or subnormal, or random bits.
    pub fn f32_hostile(&mut self, lo: f32, hi: f32) -> f32 {
        if self.chance(75) {
            return self.uniform(lo as f64, hi as f64) as f32;
        }
        const ODD: [f32; 12] = [
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            1e30,
            -1e30,
            0.0,
            -0.0,
            f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
        ];
        if self.chance(80) {
            *self.pick(&ODD)
        } else {
            f32::from_bits(self.u32())
        }
    }

    /// Mostly one of `good` (e.g. the target's system id); otherwise any byte.
    pub fn id(&mut self, good: &[u8]) -> u8 {
        if !good.is_empty() && self.chance(80) {
            *self.pick(good)
        } else {
            self.u8()
        }
    }
}

/// What an input is. Each target counts its outcomes per kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    /// Random bytes, sometimes starting with a MAVLink magic byte.
    RandomBytes,
    /// One valid MAVLink 2 frame (signed with the key when the generator signs).
    Valid,
    /// One valid MAVLink 1 frame (MAVLink 2 for message ids above 255).
    ValidV1,
    /// A CRC-valid (and correctly signed) frame with 1-4 payload bytes overwritten.
    Mutated,
    /// A valid frame cut short.
    Truncated,
    /// The last valid or mutated frame sent alone, again, byte for byte, once or twice.
    Duplicated,
    /// A frame whose CRC was computed with a wrong CRC_EXTRA.
    WrongCrcExtra,
    /// A CRC-valid frame whose payload length runs past the message's fields.
    LongPayload,
    /// A frame signed with another key, or with its signature or timestamp corrupted.
    BadSignature,
    /// An unsigned MAVLink 2 frame (refused where signing is required).
    Unsigned,
    /// 2-8 frames of the kinds above in one datagram, garbage between some.
    Concatenated,
    /// Up to 8 KiB of garbage with a few valid frames inside.
    Oversized,
}

impl Kind {
    pub const ALL: [Kind; 12] = [
        Kind::RandomBytes,
        Kind::Valid,
        Kind::ValidV1,
        Kind::Mutated,
        Kind::Truncated,
        Kind::Duplicated,
        Kind::WrongCrcExtra,
        Kind::LongPayload,
        Kind::BadSignature,
        Kind::Unsigned,
        Kind::Concatenated,
        Kind::Oversized,
    ];

    /// Relative frequency: the kinds that reach the handlers come more often.
    fn weight(self) -> usize {
        match self {
            Kind::Valid => 6,
            Kind::Mutated => 4,
            Kind::ValidV1 | Kind::Duplicated | Kind::Concatenated => 2,
            Kind::Oversized => 1,
            _ => 1,
        }
    }
}

/// One hostile datagram.
#[derive(Debug, Clone)]
pub struct Input {
    pub kind: Kind,
    pub bytes: Vec<u8>,
}

/// How a frame is signed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sign {
    No,
    Key,
}

/// What is done to a frame between serialization and its CRC.
enum Edit {
    None,
    Payload(Vec<(usize, u8)>),
    CrcExtraXor(u8),
    Extend(Vec<u8>),
}

/// The generator: seeded, deterministic in the kinds and bytes it produces (signed frames
/// excepted, see the crate doc).
pub struct Generator<F: FnMut(&mut Rng) -> MavMessage> {
    pub rng: Rng,
    make: F,
    senders: Vec<(u8, u8)>,
    signer: Option<SigningData>,
    wrong: SigningData,
    last: Vec<u8>,
    seq: u8,
    kinds: Vec<Kind>,
}

impl<F: FnMut(&mut Rng) -> MavMessage> Generator<F> {
    /// `make` builds one message the target handles; `senders` are plausible (sysid, compid)
    /// of whoever talks to the target.
    pub fn new(seed: u64, senders: &[(u8, u8)], make: F) -> Self {
        let kinds = Kind::ALL
            .iter()
            .flat_map(|k| std::iter::repeat_n(*k, k.weight()))
            .collect();
        Generator {
            rng: Rng::new(seed),
            make,
            senders: senders.to_vec(),
            signer: None,
            wrong: signing_data([0x5a; 32]),
            last: Vec::new(),
            seq: 0,
            kinds,
        }
    }

    /// Sign valid frames with `secret` (the receiver's key); wrong signatures use another key.
    pub fn with_signing(mut self, secret: [u8; 32]) -> Self {
        let wrong = secret.map(|b| b ^ 0xa5);
        self.signer = Some(signing_data(secret));
        self.wrong = signing_data(wrong);
        self
    }

    pub fn next_input(&mut self) -> Input {
        let kind = *self.rng.pick(&self.kinds);
        let bytes = self.bytes_of(kind);
        // Only a frame sent alone is sure to have reached the receiver (inside concatenated
        // bytes a bad frame before it may hide it), so only such a frame is duplicated later.
        if matches!(kind, Kind::Valid | Kind::Mutated) {
            self.last.clone_from(&bytes);
        }
        Input { kind, bytes }
    }

    fn bytes_of(&mut self, kind: Kind) -> Vec<u8> {
        match kind {
            Kind::RandomBytes => {
                let n = self.rng.below(300);
                let mut b = self.rng.bytes(n);
                if !b.is_empty() && self.rng.chance(50) {
                    b[0] = *self.rng.pick(&[0xfd, 0xfe]);
                }
                b
            }
            Kind::Valid => self.frame(Sign::Key, Edit::None),
            Kind::ValidV1 => {
                let msg = self.message();
                let mut header = self.header();
                // MAVLink 1 has 8-bit system ids.
                header.system_id &= 0xff;
                if msg.message_id() > 255 {
                    return self.v2(header, &msg, Sign::No, Edit::None);
                }
                v1(header, &msg, Edit::None)
            }
            Kind::Mutated => {
                let n = 1 + self.rng.below(4);
                let edits: Vec<(usize, u8)> = (0..n)
                    .map(|_| (self.rng.below(256), self.hostile_byte()))
                    .collect();
                self.frame(Sign::Key, Edit::Payload(edits))
            }
            Kind::Truncated => {
                let mut b = self.frame(Sign::Key, Edit::None);
                let keep = self.rng.below(b.len());
                b.truncate(keep);
                b
            }
            Kind::Duplicated => {
                // Nothing sent alone yet: an unsigned frame (no duplicate, refused when signing).
                if self.last.is_empty() {
                    return self.frame(Sign::No, Edit::None);
                }
                let mut b = self.last.clone();
                if self.rng.chance(30) {
                    b.extend_from_slice(&self.last);
                }
                b
            }
            Kind::WrongCrcExtra => {
                let x = 1 + self.rng.below(255) as u8;
                self.frame(Sign::Key, Edit::CrcExtraXor(x))
            }
            Kind::LongPayload => {
                let n = 1 + self.rng.below(64);
                let tail = self.rng.bytes(n);
                self.frame(Sign::Key, Edit::Extend(tail))
            }
            Kind::BadSignature => self.bad_signature(),
            Kind::Unsigned => self.frame(Sign::No, Edit::None),
            Kind::Concatenated => self.concatenated(),
            Kind::Oversized => self.oversized(),
        }
    }

    /// A byte that tends to break enums and floats: 0, 0xff, 0x7f, 0x80, a NaN/inf exponent
    /// byte, or anything.
    fn hostile_byte(&mut self) -> u8 {
        if self.rng.chance(60) {
            *self
                .rng
                .pick(&[0x00, 0xff, 0x7f, 0x80, 0x7f, 0xc0, 0xfe, 0x01])
        } else {
            self.rng.u8()
        }
    }

    /// The target's message, or now and then the default of some other message.
    fn message(&mut self) -> MavMessage {
        if self.rng.chance(8) {
            for _ in 0..16 {
                let id = self.rng.below(400) as u32;
                if let Some(m) = MavMessage::default_message_from_id(id) {
                    return m;
                }
            }
        }
        (self.make)(&mut self.rng)
    }

    fn header(&mut self) -> MavHeader {
        let (sys, comp) = if self.senders.is_empty() {
            (self.rng.u8(), self.rng.u8())
        } else {
            *self.rng.pick(&self.senders)
        };
        let system_id = match self.rng.below(100) {
            0 => 256 + self.rng.u32() % 0xffff,
            1..=14 => self.rng.u8() as u32,
            _ => sys as u32,
        };
        let component_id = if self.rng.chance(10) {
            self.rng.u8()
        } else {
            comp
        };
        self.seq = if self.rng.chance(10) {
            self.rng.u8()
        } else {
            self.seq.wrapping_add(1)
        };
        MavHeader {
            system_id,
            component_id,
            sequence: self.seq,
        }
    }

    /// One MAVLink 2 frame of the target's messages.
    fn frame(&mut self, sign: Sign, edit: Edit) -> Vec<u8> {
        let msg = self.message();
        let header = self.header();
        self.v2(header, &msg, sign, edit)
    }

    fn v2(&self, header: MavHeader, msg: &MavMessage, sign: Sign, edit: Edit) -> Vec<u8> {
        let signer = match sign {
            Sign::No => None,
            Sign::Key => self.signer.as_ref(),
        };
        let mut raw = MAVLinkV2MessageRaw::new();
        if signer.is_some() {
            raw.serialize_message_for_signing(header, msg);
        } else {
            raw.serialize_message(header, msg);
        }
        let sysid32 = raw.incompatibility_flags() & mavlink::consts::v2::IFLAG_SYSID32 != 0;
        let header_size = if sysid32 { 12 } else { 9 };
        apply_edit(
            raw.as_mut_slice(),
            header_size,
            MavMessage::extra_crc(msg.message_id()),
            edit,
        );
        if let Some(s) = signer {
            s.sign_message(&mut raw);
        }
        raw.raw_bytes().to_vec()
    }

    fn bad_signature(&mut self) -> Vec<u8> {
        let msg = self.message();
        let header = self.header();
        let signer = self.signer.as_ref().unwrap_or(&self.wrong);
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, &msg);
        match self.rng.below(3) {
            0 => self.wrong.sign_message(&mut raw),
            1 => {
                signer.sign_message(&mut raw);
                let i = self.rng.below(6);
                raw.signature_value_mut()[i] ^= 1 + self.rng.below(255) as u8;
            }
            _ => {
                signer.sign_message(&mut raw);
                let i = self.rng.below(6);
                raw.signature_timestamp_bytes_mut()[i] ^= 1 + self.rng.below(255) as u8;
            }
        }
        raw.raw_bytes().to_vec()
    }

    fn concatenated(&mut self) -> Vec<u8> {
        let n = 2 + self.rng.below(7);
        let mut out = Vec::new();
        for _ in 0..n {
            let kind = loop {
                let k = *self.rng.pick(&self.kinds);
                if !matches!(k, Kind::Concatenated | Kind::Oversized) {
                    break k;
                }
            };
            out.extend(self.bytes_of(kind));
            if self.rng.chance(20) {
                let g = self.rng.below(8);
                out.extend(self.rng.bytes(g));
            }
        }
        out
    }

    fn oversized(&mut self) -> Vec<u8> {
        let n = 280 + self.rng.below(8 * 1024);
        let mut out = self.rng.bytes(n);
        for _ in 0..self.rng.below(4) {
            let f = self.frame(Sign::Key, Edit::None);
            let at = self.rng.below(out.len() - f.len() + 1);
            out[at..at + f.len()].copy_from_slice(&f);
        }
        out
    }
}

fn signing_data(secret: [u8; 32]) -> SigningData {
    SigningData::from_config(SigningConfig::new(secret, 0, true, false))
}

/// A MAVLink 1 frame of `msg` (message id at most 255).
fn v1(header: MavHeader, msg: &MavMessage, edit: Edit) -> Vec<u8> {
    let mut raw = MAVLinkV1MessageRaw::new();
    raw.serialize_message(header, msg);
    apply_edit(
        raw.as_mut_slice(),
        5,
        MavMessage::extra_crc(msg.message_id()),
        edit,
    );
    raw.raw_bytes().to_vec()
}

/// Edit a serialized frame in `buf` (STX, `header_size` header bytes starting with the payload
/// length, payload, CRC) and recompute its CRC, with `extra` as CRC_EXTRA (xored for
/// [`Edit::CrcExtraXor`]).
fn apply_edit(buf: &mut [u8], header_size: usize, extra: u8, edit: Edit) {
    let at = 1 + header_size;
    let mut len = buf[1] as usize;
    let mut extra = extra;
    match edit {
        Edit::None => {}
        Edit::Payload(edits) => {
            // A trimmed MAVLink 2 payload may be empty: write into the untrimmed part then.
            if len == 0 {
                len = 1;
                buf[1] = 1;
            }
            for (i, b) in edits {
                buf[at + i % len] = b;
            }
        }
        Edit::CrcExtraXor(x) => extra ^= x,
        Edit::Extend(tail) => {
            let room = (255 - len).min(buf.len() - at - len - 2 - 13);
            let n = tail.len().min(room);
            buf[at + len..at + len + n].copy_from_slice(&tail[..n]);
            len += n;
            buf[1] = len as u8;
        }
    }
    let crc = calculate_crc(&buf[1..at + len], extra);
    buf[at + len..at + len + 2].copy_from_slice(&crc.to_le_bytes());
}

/// Outcome counts of one target, by input kind and outcome class.
#[derive(Debug, Default, Clone)]
pub struct Tally {
    counts: std::collections::BTreeMap<(Kind, &'static str), u64>,
    pub inputs: u64,
    /// The first input that panicked: its kind, bytes (hex) and the panic message.
    pub first_panic: Option<(Kind, String, String)>,
    /// Wall-clock seconds of the run (reported, never asserted).
    pub seconds: f64,
}

/// The outcome class of an input whose handling panicked.
pub const PANIC: &str = "PANIC";

/// Feed `n` inputs of `gen` to `target`, which handles one input and names its outcome class.
/// Every input is counted exactly once. A panic is caught (`catch_unwind`), counted as
/// [`PANIC`] with the input kept in [`Tally::first_panic`], and ends the run (the target's
/// state may be broken after it).
pub fn drive<F: FnMut(&mut Rng) -> MavMessage>(
    n: u64,
    gen: &mut Generator<F>,
    mut target: impl FnMut(&Input) -> &'static str,
) -> Tally {
    let mut tally = Tally::default();
    let start = std::time::Instant::now();
    for _ in 0..n {
        let input = gen.next_input();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target(&input)));
        match r {
            Ok(outcome) => tally.add(input.kind, outcome),
            Err(e) => {
                tally.add(input.kind, PANIC);
                let msg = e
                    .downcast_ref::<String>()
                    .cloned()
                    .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                    .unwrap_or_default();
                let hex = input.bytes.iter().map(|b| format!("{b:02x}")).collect();
                tally.first_panic = Some((input.kind, hex, msg));
                break;
            }
        }
    }
    tally.seconds = start.elapsed().as_secs_f64();
    tally
}

impl Tally {
    pub fn add(&mut self, kind: Kind, outcome: &'static str) {
        *self.counts.entry((kind, outcome)).or_default() += 1;
        self.inputs += 1;
    }

    /// Inputs counted in any class (equals [`Tally::inputs`] by construction; the tests check
    /// it against their own loop count).
    pub fn total(&self) -> u64 {
        self.counts.values().sum()
    }

    /// Count of one kind in one outcome class.
    pub fn get(&self, kind: Kind, outcome: &str) -> u64 {
        self.counts
            .iter()
            .filter(|((k, o), _)| *k == kind && *o == outcome)
            .map(|(_, n)| n)
            .sum()
    }

    /// Count of one outcome class over all kinds.
    pub fn outcome(&self, outcome: &str) -> u64 {
        self.counts
            .iter()
            .filter(|((_, o), _)| *o == outcome)
            .map(|(_, n)| n)
            .sum()
    }

    /// Count of one kind over all outcome classes.
    pub fn kind(&self, kind: Kind) -> u64 {
        self.counts
            .iter()
            .filter(|((k, _), _)| *k == kind)
            .map(|(_, n)| n)
            .sum()
    }

    /// One line per outcome class, then one per kind (for the test log and the docs).
    pub fn report(&self) -> String {
        let mut outcomes: Vec<&'static str> = self.counts.keys().map(|(_, o)| *o).collect();
        outcomes.sort_unstable();
        outcomes.dedup();
        let rate = self.inputs as f64 / self.seconds.max(1e-9);
        let mut s = format!(
            "inputs {} in {:.2} s ({rate:.0} inputs/s)\n",
            self.inputs, self.seconds
        );
        for o in outcomes {
            s += &format!("  outcome {o:<14} {}\n", self.outcome(o));
        }
        for k in Kind::ALL {
            s += &format!("  kind {:<14} {}\n", format!("{k:?}"), self.kind(k));
        }
        s
    }
}

/// Inputs per target: `SWARM_FUZZ_INPUTS` if set (the benchmark), else `default` (CI).
pub fn inputs_from_env(default: u64) -> u64 {
    std::env::var("SWARM_FUZZ_INPUTS")
        .ok()
        .and_then(|s| s.replace('_', "").parse().ok())
        .unwrap_or(default)
}

/// The seed: `SWARM_FUZZ_SEED` if set, else `default`.
pub fn seed_from_env(default: u64) -> u64 {
    std::env::var("SWARM_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(default)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;
    use mavlink::MavlinkReader;

    fn gen(seed: u64) -> Generator<impl FnMut(&mut Rng) -> MavMessage> {
        Generator::new(seed, &[(255, 190)], |_| {
            MavMessage::HEARTBEAT(HEARTBEAT_DATA::default())
        })
    }

    fn frames(b: &[u8]) -> usize {
        let mut r = MavlinkReader::new(b);
        let mut n = 0;
        while r.read_any_raw_message::<MavMessage>().is_ok() {
            n += 1;
        }
        n
    }

    #[test]
    fn same_seed_same_inputs() {
        let (mut a, mut b) = (gen(9), gen(9));
        for _ in 0..2000 {
            let (x, y) = (a.next_input(), b.next_input());
            assert_eq!(x.kind, y.kind);
            // Signatures carry wall-clock timestamps (without a key only bad signatures are
            // signed, alone or among concatenated frames).
            if !matches!(x.kind, Kind::BadSignature | Kind::Concatenated) {
                assert_eq!(x.bytes, y.bytes, "{:?}", x.kind);
            }
        }
    }

    #[test]
    fn kinds_are_what_they_say() {
        let mut g = gen(3);
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..20_000 {
            let i = g.next_input();
            seen.insert(i.kind);
            match i.kind {
                Kind::Valid | Kind::Unsigned | Kind::ValidV1 | Kind::Mutated => {
                    assert_eq!(frames(&i.bytes), 1, "{:?}", i.kind)
                }
                Kind::LongPayload => assert!(frames(&i.bytes) <= 1),
                Kind::WrongCrcExtra | Kind::Truncated => {
                    assert_eq!(frames(&i.bytes), 0, "{:?}", i.kind)
                }
                _ => {}
            }
        }
        assert_eq!(seen.len(), Kind::ALL.len(), "every kind is produced");
    }

    #[test]
    fn hostile_floats_include_non_finite() {
        let mut r = Rng::new(1);
        let v: Vec<f32> = (0..1000).map(|_| r.f32_hostile(-1.0, 1.0)).collect();
        assert!(v.iter().any(|x| x.is_nan()));
        assert!(v.iter().any(|x| x.is_infinite()));
        assert!(v.iter().filter(|x| (-1.0..1.0).contains(*x)).count() > 600);
    }
}
