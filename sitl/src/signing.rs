//! MAVLink 2 signing of one emulated vehicle (`[sitl] signing_key_file`), on rust-mavlink's
//! `SigningData`, as an autopilot with signing required does it: every frame the vehicle sends
//! is signed, and a received frame is acted on only if it is signed with the key and its
//! timestamp is newer than its stream's (link id, sysid, compid) last one — a new stream may be
//! at most a minute older than the newest timestamp known. Each vehicle has its own state, as each
//! PX4 instance would.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkMessageRaw, MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};
use swarm_config::SigningKey;

/// How a received frame fared.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accepted,
    /// Not signed (MAVLink 1 included).
    Unsigned,
    /// Signed, but not with this key.
    BadSignature,
    /// Correctly signed with an old timestamp: a frame re-sent.
    Replayed,
}

/// One vehicle's key and signing state.
pub struct VehicleSigning {
    key: SigningKey,
    data: SigningData,
}

impl std::fmt::Debug for VehicleSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VehicleSigning")
            .field("key", &self.key)
            .finish()
    }
}

impl VehicleSigning {
    pub fn new(key: &SigningKey) -> VehicleSigning {
        VehicleSigning {
            key: key.clone(),
            data: SigningData::from_config(SigningConfig::new(key.secret(), 0, true, false)),
        }
    }

    /// Append `msg` as a signed MAVLink 2 frame to `buf`.
    pub fn write(&self, buf: &mut Vec<u8>, header: MavHeader, msg: &MavMessage) {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        self.data.sign_message(&mut raw);
        buf.extend_from_slice(raw.raw_bytes());
    }

    pub fn check(&self, raw: &MAVLinkMessageRaw) -> Verdict {
        let MAVLinkMessageRaw::V2(m) = raw else {
            return Verdict::Unsigned;
        };
        if m.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED == 0 {
            return Verdict::Unsigned;
        }
        if self.data.verify_signature(m) {
            return Verdict::Accepted;
        }
        let mut sig = [0u8; 6];
        m.calculate_signature(&self.key.secret(), &mut sig);
        if sig == m.signature_value() {
            Verdict::Replayed
        } else {
            Verdict::BadSignature
        }
    }
}
