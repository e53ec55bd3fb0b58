//! The component ids of the leaders on the GCS face, in this one place.
//!
//! A leader is no standard MAVLink component, so it takes an id MAVLink reserves for private use:
//! MAV_COMP_ID_USER1..USER75 = 25..=99 ([`PRIVATE_FIRST`]..=[`PRIVATE_LAST`]). One id of that
//! range is a standard component after all, MAV_COMP_ID_TELEMETRY_RADIO = 68 (SiK radios send
//! RADIO_STATUS from it), so it is skipped, and so is swarmctl's own `[gcs] compid` should it
//! be set inside the range. Leader k gets the k-th free id from `[gcs] leader_compid_base`
//! (default 25) on: 25..=67 for leaders 0..=42, 69..=99 for leaders 43..=73, i.e. at most
//! [`leader_capacity`] = 74 leaders with the defaults. Leaders past the range are not exposed
//! (a warning says how many): their vehicles still fly and are relayed with their own sysids.

/// MAV_COMP_ID_USER1: the first component id MAVLink reserves for private use.
pub const PRIVATE_FIRST: u8 = 25;
/// MAV_COMP_ID_USER75: the last one.
pub const PRIVATE_LAST: u8 = 99;
/// MAV_COMP_ID_TELEMETRY_RADIO: a standard component inside the private range.
pub const TELEMETRY_RADIO: u8 = 68;

/// The ids leaders may take from `base` on, in order (swarmctl's own `own` and 68 left out).
fn free_ids(base: u8, own: u8) -> impl Iterator<Item = u8> {
    (base.max(PRIVATE_FIRST)..=PRIVATE_LAST).filter(move |&c| c != TELEMETRY_RADIO && c != own)
}

/// Component id of each of `n` leaders (config order) from `base` on; `None`: past the range,
/// not exposed.
pub fn leader_compids(n: usize, base: u8, own: u8) -> Vec<Option<u8>> {
    let mut ids = free_ids(base, own);
    (0..n).map(|_| ids.next()).collect()
}

/// How many leaders can be exposed from `base` (74 with the defaults).
pub fn leader_capacity(base: u8, own: u8) -> usize {
    free_ids(base, own).count()
}

/// Whether `base` is a valid `[gcs] leader_compid_base`: inside the private range and not 68.
pub fn check_base(base: u8) -> Result<(), String> {
    if !(PRIVATE_FIRST..=PRIVATE_LAST).contains(&base) {
        return Err(format!(
            "{base} is outside MAVLink's private component ids {PRIVATE_FIRST}..={PRIVATE_LAST} \
             (MAV_COMP_ID_USER1..USER75); the ids outside it belong to standard components"
        ));
    }
    if base == TELEMETRY_RADIO {
        return Err(format!(
            "{base} is MAV_COMP_ID_TELEMETRY_RADIO, a standard component"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leaders_take_private_ids_and_skip_the_radio() {
        let ids = leader_compids(100, PRIVATE_FIRST, 191);
        assert_eq!(ids[0], Some(25));
        assert_eq!(ids[42], Some(67));
        assert_eq!(ids[43], Some(69), "68 is the telemetry radio");
        assert_eq!(ids[73], Some(99));
        assert_eq!(ids[74], None, "past USER75: hidden");
        assert_eq!(ids.iter().flatten().count(), 74);
        assert_eq!(leader_capacity(PRIVATE_FIRST, 191), 74);
        assert!(ids
            .iter()
            .flatten()
            .all(|&c| (25..=99).contains(&c) && c != 68));
        // swarmctl's own id inside the range is skipped too.
        let ids = leader_compids(3, 30, 31);
        assert_eq!(ids, vec![Some(30), Some(32), Some(33)]);
        assert_eq!(leader_capacity(90, 191), 10);
    }

    #[test]
    fn bases_outside_the_private_range_are_refused() {
        assert!(check_base(25).is_ok() && check_base(99).is_ok());
        for b in [0, 24, 68, 100, 191, 255] {
            assert!(check_base(b).is_err(), "{b}");
        }
    }
}
