//! MAVLink 2 message signing of one link (a vehicle link or the GCS face), on rust-mavlink's
//! `SigningData`: the one place where swarmctl signs what it sends and checks what it receives.
//!
//! With a key, every frame sent is MAVLink 2 with the signed flag, a 48-bit timestamp (10 µs
//! units since 2015-01-01 00:00 UTC, never repeating on this link) and the first 6 bytes of
//! SHA-256(key, frame). A frame received is accepted only if it is signed, its signature matches
//! the key, and its timestamp is newer than the last one accepted on its stream (link id, system
//! id, component id) — or, for a stream not seen yet, at most one minute older than the newest
//! timestamp this link knows. This is the MAVLink signing spec's replay protection, as
//! rust-mavlink implements it in `SigningData::verify_signature`. Everything else is dropped and
//! counted ([`SigningStats`]): unsigned frames (MAVLink 1 included), wrong signatures (another key,
//! corrupted), and replays (a correct signature with an old timestamp: a frame re-sent).

use std::sync::atomic::{AtomicU64, Ordering};

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};

pub use crate::config::{KeyError, SigningKey};

/// The link id our signatures carry. Each of swarmctl's links has its own socket and its own
/// timestamp, and a peer sees only one of them, so every link uses 0 (what pymavlink and
/// MAVProxy use by default).
pub const LINK_ID: u8 = 0;

/// Frames a signing link refused.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SigningStats {
    /// Unsigned frames (and MAVLink 1 frames, which cannot be signed).
    pub unsigned: u64,
    /// Signed frames whose signature does not match the key.
    pub bad_signature: u64,
    /// Correctly signed frames with a timestamp not newer than their stream's last one.
    pub replayed: u64,
}

impl SigningStats {
    pub fn total(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replayed
    }
}

/// How a received frame fared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    Unsigned,
    BadSignature,
    Replayed,
}

/// The signing state of one link: key, outgoing timestamp, per-stream timestamps, counters.
pub struct Signing {
    key: SigningKey,
    data: SigningData,
    unsigned: AtomicU64,
    bad_signature: AtomicU64,
    replayed: AtomicU64,
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Signing")
            .field("key", &self.key)
            .field("stats", &self.stats())
            .finish()
    }
}

impl Signing {
    /// Sign outgoing frames and accept only signed ones.
    pub fn new(key: &SigningKey) -> Signing {
        Signing {
            key: key.clone(),
            data: SigningData::from_config(SigningConfig::new(key.secret(), LINK_ID, true, false)),
            unsigned: AtomicU64::new(0),
            bad_signature: AtomicU64::new(0),
            replayed: AtomicU64::new(0),
        }
    }

    /// Frame `msg` as a signed MAVLink 2 frame.
    pub fn frame(&self, header: MavHeader, msg: &MavMessage) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        self.data.sign_message(&mut raw);
        raw
    }

    /// Check one received frame (and count it if refused).
    pub fn check(&self, raw: &MAVLinkMessageRaw) -> Verdict {
        let verdict = match raw {
            MAVLinkMessageRaw::V1(_) => Verdict::Unsigned,
            MAVLinkMessageRaw::V2(m) => self.check_v2(m),
        };
        let counter = match verdict {
            Verdict::Accepted => return verdict,
            Verdict::Unsigned => &self.unsigned,
            Verdict::BadSignature => &self.bad_signature,
            Verdict::Replayed => &self.replayed,
        };
        counter.fetch_add(1, Ordering::Relaxed);
        verdict
    }

    fn check_v2(&self, m: &MAVLinkV2MessageRaw) -> Verdict {
        if m.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
            return Verdict::Unsigned;
        }
        if self.data.verify_signature(m) {
            return Verdict::Accepted;
        }
        // Refused: a matching signature means the timestamp was too old (a replay).
        let mut sig = [0u8; 6];
        m.calculate_signature(&self.key.secret(), &mut sig);
        if sig == m.signature_value() {
            Verdict::Replayed
        } else {
            Verdict::BadSignature
        }
    }

    pub fn stats(&self) -> SigningStats {
        SigningStats {
            unsigned: self.unsigned.load(Ordering::Relaxed),
            bad_signature: self.bad_signature.load(Ordering::Relaxed),
            replayed: self.replayed.load(Ordering::Relaxed),
        }
    }
}

/// Frame `msg` for sending: signed with `signing`, plain MAVLink 2 without.
pub fn frame(
    signing: Option<&Signing>,
    header: MavHeader,
    msg: &MavMessage,
) -> MAVLinkV2MessageRaw {
    match signing {
        Some(s) => s.frame(header, msg),
        None => {
            let mut raw = MAVLinkV2MessageRaw::new();
            raw.serialize_message(header, msg);
            raw
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::wire::split_datagram;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    fn header(sysid: u32) -> MavHeader {
        MavHeader {
            system_id: sysid,
            component_id: 1,
            sequence: 0,
        }
    }

    fn verdicts(rx: &Signing, d: &[u8]) -> Vec<u32> {
        let mut seen = vec![];
        split_datagram(d, Some(rx), |f| seen.push(f.header.system_id));
        seen
    }

    #[test]
    fn accepts_signed_refuses_unsigned_wrong_key_and_replays() {
        let key = SigningKey::from_bytes([7; 32]);
        let tx = Signing::new(&key);
        let rx = Signing::new(&key);
        let other = Signing::new(&SigningKey::from_bytes([8; 32]));
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());

        let good = tx.frame(header(3), &hb).raw_bytes().to_vec();
        assert_eq!(verdicts(&rx, &good), vec![3]);
        // The same bytes again: the stream's timestamp did not advance.
        assert_eq!(verdicts(&rx, &good), Vec::<u32>::new());
        let next = tx.frame(header(3), &hb).raw_bytes().to_vec();
        assert_eq!(verdicts(&rx, &next), vec![3], "a newer frame passes");

        let plain = frame(None, header(4), &hb).raw_bytes().to_vec();
        let forged = other.frame(header(5), &hb).raw_bytes().to_vec();
        let mut both = plain.clone();
        both.extend(&forged);
        assert_eq!(verdicts(&rx, &both), Vec::<u32>::new());
        assert_eq!(
            rx.stats(),
            SigningStats {
                unsigned: 1,
                bad_signature: 1,
                replayed: 1,
            }
        );
        // Without signing, both pass (the flag is ignored) and nothing is counted.
        let mut seen = vec![];
        split_datagram(&both, None, |f| seen.push(f.header.system_id));
        assert_eq!(seen, vec![4, 5]);
    }

    #[test]
    fn debug_redacts_the_key() {
        let s = Signing::new(&SigningKey::from_bytes([0x5a; 32]));
        let d = format!("{s:?}");
        assert!(d.contains("redacted") && !d.contains("90"), "{d}");
    }
}
