//! What the view shows, and its encoding on the WebSocket.
//!
//! A [`Snapshot`] is one instant of the swarm as plain data (filled by the run loop, or read
//! back from a finished run's tables by [`super::replay`]); [`Meta`] is what does not change
//! during a flight (names, networks, the geofence). On the wire:
//!
//! * `meta` (JSON text), once per connection ([`meta_json`]).
//! * a frame (binary, [`encode_frame`]) at 10-20 Hz: every vehicle's position as `Float32`,
//!   their leaders' positions (small swarms only), one state byte per vehicle and the active
//!   separation pairs (capped). Little-endian, laid out so the page reads it with typed arrays
//!   and no copy; 10,000 vehicles take 130 kB.
//! * `table` (JSON text) at 2 Hz: one page of the vehicle table and the swarm's figures
//!   ([`table_json`]), so its size does not grow with the swarm.

use serde::Serialize;

/// First four bytes of every binary frame.
pub const MAGIC: [u8; 4] = *b"SWV1";
/// Bytes before the positions.
pub const HEADER_BYTES: usize = 40;
/// Above this many vehicles the frames carry no leader positions (the page draws no trails
/// either): the frame stays at 13 bytes per vehicle.
pub const TARGETS_MAX: usize = 2000;
/// Most separation pairs a frame carries.
pub const PAIRS_MAX: usize = 20_000;
/// Header flag: the leader positions follow the positions.
pub const FLAG_TARGETS: u32 = 1;
/// Rows of one page of the vehicle table.
pub const PAGE_ROWS: usize = 50;

/// What a vehicle is doing, as the view colours it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[repr(u8)]
pub enum Mode {
    /// Known, not (yet) flown: waiting for the mission or its bring-up.
    Idle = 0,
    /// Setpoints stream; not yet armed in OFFBOARD.
    Streaming = 1,
    /// Flown by the law.
    Controlled = 2,
    /// Landing, no longer flown by the law.
    Landing = 3,
    /// Its link is lost.
    Lost = 4,
    /// A recorded position (replay): no mode was recorded.
    Recorded = 5,
}

impl Mode {
    pub fn from_code(c: u8) -> Option<Mode> {
        [
            Mode::Idle,
            Mode::Streaming,
            Mode::Controlled,
            Mode::Landing,
            Mode::Lost,
            Mode::Recorded,
        ]
        .get(c as usize)
        .copied()
    }
}

/// One vehicle at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    /// ENU position (m).
    pub pos: [f32; 3],
    /// Its leader's position (ENU, m), if it follows one now.
    pub target: Option<[f32; 3]>,
    pub mode: Mode,
    pub armed: bool,
    /// Seconds since the vehicle was last heard (NaN: never, or not recorded).
    pub link_age_s: f32,
    /// Distance to its leader (m; NaN without one).
    pub tracking_error_m: f32,
}

/// The closest pair of vehicles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Closest {
    /// Its vehicles' indices, when known (a replay of a large swarm records the distance only).
    pub pair: Option<(u32, u32)>,
    pub distance_m: f64,
}

/// One instant of the swarm, as the view shows it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Snapshot {
    /// Run clock (s), or the recorded time in a replay.
    pub t: f64,
    /// The mission phase (`bring_up`, `mission`, `landing`...; `replay` in a replay).
    pub phase: String,
    /// One per vehicle, in config order.
    pub vehicles: Vec<VehicleView>,
    /// The law's active separation pairs (vehicle indices) of the last tick.
    pub pairs: Vec<(u32, u32)>,
    pub closest: Option<Closest>,
    /// The last control tick's law time (µs; NaN when not known).
    pub loop_us: f64,
    /// Deadlines the loop missed so far.
    pub missed: u64,
}

/// What does not change during a flight.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Meta {
    /// The scenario's name.
    pub scenario: String,
    pub names: Vec<String>,
    pub networks: Vec<String>,
    pub sysids: Vec<u8>,
    /// The geofence box (ENU min and max corners), if configured.
    pub geofence: Option<[[f64; 3]; 2]>,
    /// The separation distance of the spheres drawn on demand (m), if known.
    pub d_safe_m: Option<f64>,
    /// A replay's time range and number of recorded frames; `None` for a live run.
    pub replay: Option<ReplayRange>,
}

/// The time span of a replay.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ReplayRange {
    pub t0: f64,
    pub t1: f64,
    pub frames: usize,
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f32(out: &mut Vec<u8>, v: f32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// The binary frame of `s`:
///
/// | bytes | content |
/// |---|---|
/// | 0..4 | [`MAGIC`] |
/// | 4..8 | u32 `n`, vehicles |
/// | 8..16 | f64 `t` |
/// | 16..20 | f32 closest distance (NaN: none) |
/// | 20..28 | i32, i32 closest pair (−1: unknown) |
/// | 28..32 | f32 law time of the last tick (µs) |
/// | 32..36 | u32 flags ([`FLAG_TARGETS`]) |
/// | 36..40 | u32 `m`, pairs |
/// | 40.. | `3n` f32 positions; `3n` f32 leader positions if flagged (NaN: none) |
/// | then | `n` u8 states ([`Mode`] code, bit 7 armed), zero-padded to 4 bytes |
/// | then | `2m` u32 pair indices |
pub fn encode_frame(s: &Snapshot) -> Vec<u8> {
    let n = s.vehicles.len();
    let targets = n <= TARGETS_MAX;
    let pairs = &s.pairs[..s.pairs.len().min(PAIRS_MAX)];
    let mut out = Vec::with_capacity(frame_len(n, targets, pairs.len()));
    out.extend_from_slice(&MAGIC);
    put_u32(&mut out, n as u32);
    out.extend_from_slice(&s.t.to_le_bytes());
    let (d, pair) = match s.closest {
        Some(c) => (c.distance_m as f32, c.pair),
        None => (f32::NAN, None),
    };
    put_f32(&mut out, d);
    let (i, j) = pair.map_or((-1, -1), |(i, j)| (i as i32, j as i32));
    out.extend_from_slice(&i.to_le_bytes());
    out.extend_from_slice(&j.to_le_bytes());
    put_f32(&mut out, s.loop_us as f32);
    put_u32(&mut out, if targets { FLAG_TARGETS } else { 0 });
    put_u32(&mut out, pairs.len() as u32);
    for v in &s.vehicles {
        v.pos.iter().for_each(|&x| put_f32(&mut out, x));
    }
    if targets {
        for v in &s.vehicles {
            let t = v.target.unwrap_or([f32::NAN; 3]);
            t.iter().for_each(|&x| put_f32(&mut out, x));
        }
    }
    out.extend(
        s.vehicles
            .iter()
            .map(|v| v.mode as u8 | if v.armed { 0x80 } else { 0 }),
    );
    out.resize(out.len().next_multiple_of(4), 0);
    for &(a, b) in pairs {
        put_u32(&mut out, a);
        put_u32(&mut out, b);
    }
    out
}

/// Length of a frame of `n` vehicles and `pairs` pairs.
pub fn frame_len(n: usize, targets: bool, pairs: usize) -> usize {
    let per = if targets { 24 } else { 12 };
    HEADER_BYTES + per * n + n.next_multiple_of(4) + 8 * pairs
}

/// `meta` for the page.
pub fn meta_json(meta: &Meta) -> String {
    #[derive(Serialize)]
    struct Msg<'a> {
        kind: &'static str,
        #[serde(flatten)]
        meta: &'a Meta,
    }
    serde_json::to_string(&Msg { kind: "meta", meta }).unwrap_or_default()
}

/// A replay's playing state, shown under the time slider.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlayState {
    pub playing: bool,
    pub speed: f64,
}

#[derive(Serialize)]
struct Row<'a> {
    i: usize,
    name: &'a str,
    network: &'a str,
    sysid: u8,
    mode: Mode,
    armed: bool,
    link_age_s: Option<f32>,
    tracking_error_m: Option<f32>,
}

#[derive(Serialize)]
struct Table<'a> {
    kind: &'static str,
    t: f64,
    phase: &'a str,
    n: usize,
    page: usize,
    pages: usize,
    rows: Vec<Row<'a>>,
    closest: Option<ClosestNamed<'a>>,
    loop_us: Option<f64>,
    missed: u64,
    pairs: usize,
    play: Option<PlayState>,
}

#[derive(Serialize)]
struct ClosestNamed<'a> {
    a: Option<&'a str>,
    b: Option<&'a str>,
    distance_m: f64,
}

/// `table`: page `page` (of [`PAGE_ROWS`] rows, clamped to the last) of the vehicle table
/// and the swarm's figures.
pub fn table_json(s: &Snapshot, meta: &Meta, page: usize, play: Option<PlayState>) -> String {
    let n = s.vehicles.len();
    let pages = n.div_ceil(PAGE_ROWS).max(1);
    let page = page.min(pages - 1);
    let name = |i: usize| meta.names.get(i).map_or("", |x| x.as_str());
    let finite = |x: f32| x.is_finite().then_some(x);
    let rows = (page * PAGE_ROWS..n.min((page + 1) * PAGE_ROWS))
        .map(|i| {
            let v = &s.vehicles[i];
            Row {
                i,
                name: name(i),
                network: meta.networks.get(i).map_or("", |x| x.as_str()),
                sysid: meta.sysids.get(i).copied().unwrap_or(0),
                mode: v.mode,
                armed: v.armed,
                link_age_s: finite(v.link_age_s),
                tracking_error_m: finite(v.tracking_error_m),
            }
        })
        .collect();
    let closest = s.closest.filter(|c| c.distance_m.is_finite()).map(|c| {
        let (a, b) = c.pair.map_or((None, None), |(a, b)| {
            (Some(name(a as usize)), Some(name(b as usize)))
        });
        ClosestNamed {
            a,
            b,
            distance_m: c.distance_m,
        }
    });
    let table = Table {
        kind: "table",
        t: s.t,
        phase: &s.phase,
        n,
        page,
        pages,
        rows,
        closest,
        loop_us: s.loop_us.is_finite().then_some(s.loop_us),
        missed: s.missed,
        pairs: s.pairs.len(),
        play,
    };
    serde_json::to_string(&table).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f32_at(b: &[u8], at: usize) -> f32 {
        f32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }

    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }

    fn snapshot(n: usize) -> Snapshot {
        let vehicles = (0..n)
            .map(|i| VehicleView {
                pos: [i as f32, -(i as f32) * 0.5, 10.0 + i as f32 * 0.25],
                target: (i % 2 == 0).then_some([1.0, 2.0, i as f32]),
                mode: if i == 1 { Mode::Lost } else { Mode::Controlled },
                armed: i != 1,
                link_age_s: 0.01,
                tracking_error_m: 0.1 * i as f32,
            })
            .collect();
        Snapshot {
            t: 12.345678901,
            phase: "mission".into(),
            vehicles,
            pairs: vec![(0, 2), (1, 4)],
            closest: Some(Closest {
                pair: Some((0, 2)),
                distance_m: 1.5,
            }),
            loop_us: 42.0,
            missed: 3,
        }
    }

    #[test]
    fn a_frame_is_laid_out_as_documented() {
        let s = snapshot(5);
        let b = encode_frame(&s);
        assert_eq!(b.len(), frame_len(5, true, 2));
        assert_eq!(&b[..4], &MAGIC);
        assert_eq!(u32_at(&b, 4), 5);
        assert_eq!(f64::from_le_bytes(b[8..16].try_into().unwrap()), s.t);
        assert_eq!(f32_at(&b, 16), 1.5);
        assert_eq!(i32::from_le_bytes(b[20..24].try_into().unwrap()), 0);
        assert_eq!(i32::from_le_bytes(b[24..28].try_into().unwrap()), 2);
        assert_eq!(f32_at(&b, 28), 42.0);
        assert_eq!(u32_at(&b, 32), FLAG_TARGETS);
        assert_eq!(u32_at(&b, 36), 2);
        for (i, v) in s.vehicles.iter().enumerate() {
            for a in 0..3 {
                assert_eq!(f32_at(&b, HEADER_BYTES + 4 * (3 * i + a)), v.pos[a]);
                let t = f32_at(&b, HEADER_BYTES + 60 + 4 * (3 * i + a));
                match v.target {
                    Some(tg) => assert_eq!(t, tg[a]),
                    None => assert!(t.is_nan()),
                }
            }
        }
        let states = HEADER_BYTES + 120;
        assert_eq!(b[states], Mode::Controlled as u8 | 0x80);
        assert_eq!(b[states + 1], Mode::Lost as u8);
        assert_eq!(Mode::from_code(b[states + 1] & 0x7f), Some(Mode::Lost));
        assert_eq!(&b[states + 5..states + 8], &[0, 0, 0], "padding");
        let pairs = states + 8;
        assert_eq!(
            (0..4)
                .map(|k| u32_at(&b, pairs + 4 * k))
                .collect::<Vec<_>>(),
            vec![0, 2, 1, 4]
        );
    }

    #[test]
    fn a_large_swarm_drops_the_leaders_and_caps_the_pairs() {
        let mut s = snapshot(TARGETS_MAX + 1);
        s.pairs = vec![(0, 1); PAIRS_MAX + 10];
        s.closest = None;
        let b = encode_frame(&s);
        assert_eq!(u32_at(&b, 32), 0);
        assert_eq!(u32_at(&b, 36) as usize, PAIRS_MAX);
        assert_eq!(b.len(), frame_len(TARGETS_MAX + 1, false, PAIRS_MAX));
        assert!(f32_at(&b, 16).is_nan());
        assert_eq!(i32::from_le_bytes(b[20..24].try_into().unwrap()), -1);
        // 10,000 vehicles: positions and states only.
        assert_eq!(frame_len(10_000, false, 0), 40 + 130_000);
    }

    #[test]
    fn the_table_is_one_page_with_names_and_the_closest_pair() {
        let s = snapshot(120);
        let meta = Meta {
            names: (0..120).map(|i| format!("d{i}")).collect(),
            networks: vec!["net".into(); 120],
            sysids: (0..120).map(|i| i as u8).collect(),
            ..Meta::default()
        };
        let v: serde_json::Value = serde_json::from_str(&table_json(&s, &meta, 2, None)).unwrap();
        assert_eq!(v["kind"], "table");
        assert_eq!(v["pages"], 3);
        assert_eq!(v["page"], 2);
        let rows = v["rows"].as_array().unwrap();
        assert_eq!(rows.len(), 20);
        assert_eq!(rows[0]["name"], "d100");
        assert_eq!(rows[0]["sysid"], 100);
        assert_eq!(rows[0]["mode"], "controlled");
        assert_eq!(v["closest"]["a"], "d0");
        assert_eq!(v["closest"]["b"], "d2");
        // A page past the end is the last one.
        let v: serde_json::Value = serde_json::from_str(&table_json(&s, &meta, 9, None)).unwrap();
        assert_eq!(v["page"], 2);
        let m: serde_json::Value = serde_json::from_str(&meta_json(&meta)).unwrap();
        assert_eq!(m["kind"], "meta");
        assert_eq!(m["names"][3], "d3");
    }
}
