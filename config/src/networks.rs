//! MAVLink networks: each is a sysid space of its own holding at most 255 vehicles.

use std::collections::HashMap;

use super::{ConfigError, Ctx};

/// Network of a vehicle that names none.
pub const DEFAULT_NETWORK: &str = "default";

/// Name of the `k`-th generated network (`net0`, `net1`, ...).
pub fn network_name(k: usize) -> String {
    format!("net{k}")
}

/// The sysid spaces of the MAVLink networks met so far: each network holds at most 255 vehicles
/// with distinct sysids; different networks may reuse a sysid.
#[derive(Default)]
pub(super) struct SysidSpaces {
    /// Network names in order of first appearance.
    pub(super) order: Vec<String>,
    /// Per network: vehicles counted so far and the owner of each sysid.
    spaces: HashMap<String, (usize, HashMap<u8, String>)>,
}

impl SysidSpaces {
    /// Assign `vehicle` (at `field`) its sysid in `network`: the one given, or 1 + its position in
    /// that network's list; errors name the network and both vehicles.
    pub(super) fn claim(
        &mut self,
        cx: &Ctx,
        field: &str,
        network: &str,
        given: Option<u8>,
        vehicle: &str,
    ) -> Result<u8, ConfigError> {
        if !valid_network_name(network) {
            return Err(cx.err(
                format!("{field}.network"),
                format!("`{network}` is not a network name (use letters, digits, `_` and `-`)"),
            ));
        }
        if !self.spaces.contains_key(network) {
            self.order.push(network.to_string());
        }
        let (count, used) = self.spaces.entry(network.to_string()).or_default();
        *count += 1;
        if *count > 255 {
            return Err(cx.err(
                format!("{field}.network"),
                format!(
                    "network `{network}` already holds 255 vehicles (MAVLink sysids 1..=255); \
                     put some on another network"
                ),
            ));
        }
        let sysid = match given {
            Some(0) => {
                return Err(cx.err(
                    format!("{field}.sysid"),
                    "0 is the broadcast id; use 1..=255",
                ))
            }
            Some(s) => s,
            None => *count as u8,
        };
        if let Some(other) = used.insert(sysid, vehicle.to_string()) {
            return Err(cx.err(
                format!("{field}.sysid"),
                format!("sysid {sysid} is already used by `{other}` in network `{network}`"),
            ));
        }
        Ok(sysid)
    }
}

/// Network names go into file names, CSV cells and status lines: keep them plain.
fn valid_network_name(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}
