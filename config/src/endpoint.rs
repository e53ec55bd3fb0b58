//! MAVLink endpoints as people type them: rust-mavlink's and pymavlink's forms (`udpout:HOST:PORT`,
//! `udpin:HOST:PORT`, `tcp:`, `tcpin:`, `tcpout:`, `serial:PATH:BAUD`) and MAVSDK's URLs
//! (`udp://[HOST]:PORT`, `udpin://`, `udpout://`, `tcp://`, `tcpin://`, `serial:///PATH[:BAUD]`).
//!
//! Host names are resolved here, when the configuration is loaded, so a name that does not
//! resolve is reported against the field that holds it. IPv4 addresses are preferred when a name
//! has both (`localhost` is `127.0.0.1`, where pymavlink and the SITL listen).

use std::net::{SocketAddr, ToSocketAddrs};

use serde::Serialize;

/// The forms [`Endpoint::parse`] accepts, listed in its errors.
pub const ACCEPTED_FORMS: &str = "udpin:HOST:PORT or udp://[HOST]:PORT (listen), \
     udpout:HOST:PORT or udpout://HOST:PORT (send to), tcp:HOST:PORT, tcpout:HOST:PORT or \
     tcp://HOST:PORT (connect to), tcpin:HOST:PORT or tcpin://HOST:PORT (accept one \
     connection), serial:PATH:BAUD or serial:///PATH[:BAUD]";

/// Baud rate of `serial:///PATH` without one (MAVSDK's default, a telemetry radio's usual rate).
pub const DEFAULT_BAUD: u32 = 57_600;

/// A MAVLink endpoint. Host names are already resolved.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize)]
pub enum Endpoint {
    /// UDP: we send to this address (the vehicle listens there).
    UdpOut(SocketAddr),
    /// UDP: we listen on this address (the vehicle sends to it).
    UdpIn(SocketAddr),
    /// TCP: we connect to this address (the vehicle, or a router, listens there).
    TcpOut(SocketAddr),
    /// TCP: we listen on this address and talk to the first connection (the latest, after a
    /// reconnection).
    TcpIn(SocketAddr),
    /// A serial port (USB, telemetry radio).
    Serial { path: Box<str>, baud: u32 },
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    UdpIn,
    UdpOut,
    TcpOut,
    TcpIn,
}

impl Endpoint {
    /// Parse (and resolve) one endpoint. The error says what is wrong and lists
    /// `ACCEPTED_FORMS`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let s = s.trim();
        if let Some(rest) = s.strip_prefix("serial:") {
            return parse_serial(s, rest);
        }
        let (kind, rest) = split_scheme(s)?;
        let addr = resolve(s, rest, kind)?;
        Ok(match kind {
            Kind::UdpIn => Endpoint::UdpIn(addr),
            Kind::UdpOut => Endpoint::UdpOut(addr),
            Kind::TcpOut => Endpoint::TcpOut(addr),
            Kind::TcpIn => Endpoint::TcpIn(addr),
        })
    }

    /// The socket address of a network endpoint (`None` for a serial port).
    pub fn addr(&self) -> Option<SocketAddr> {
        match self {
            Endpoint::UdpOut(a) | Endpoint::UdpIn(a) | Endpoint::TcpOut(a) | Endpoint::TcpIn(a) => {
                Some(*a)
            }
            Endpoint::Serial { .. } => None,
        }
    }

    /// A UDP endpoint (the GCS face speaks only UDP).
    pub fn is_udp(&self) -> bool {
        matches!(self, Endpoint::UdpOut(_) | Endpoint::UdpIn(_))
    }
}

fn form_error(s: &str, what: &str) -> String {
    format!("`{s}`: {what}; the accepted forms are {ACCEPTED_FORMS}")
}

/// The transport and the `HOST:PORT` after it.
fn split_scheme(s: &str) -> Result<(Kind, &str), String> {
    // MAVSDK's URLs first (`udp://` must not be read as pymavlink's `udp:` + `//...`).
    const URLS: [(&str, Kind); 5] = [
        ("udp://", Kind::UdpIn),
        ("udpin://", Kind::UdpIn),
        ("udpout://", Kind::UdpOut),
        ("tcp://", Kind::TcpOut),
        ("tcpin://", Kind::TcpIn),
    ];
    for (prefix, kind) in URLS {
        if let Some(rest) = s.strip_prefix(prefix) {
            return Ok((kind, rest));
        }
    }
    let Some((scheme, rest)) = s.split_once(':') else {
        return Err(form_error(s, "no transport given"));
    };
    let kind = match scheme {
        "udpin" | "udp" => Kind::UdpIn,
        "udpout" => Kind::UdpOut,
        "tcp" | "tcpout" => Kind::TcpOut,
        "tcpin" => Kind::TcpIn,
        other
            if other.is_empty()
                || other.parse::<u16>().is_ok()
                || other.contains('.')
                || rest.parse::<u16>().is_ok() =>
        {
            return Err(form_error(s, "no transport given"));
        }
        other => return Err(form_error(s, &format!("unknown transport `{other}`"))),
    };
    Ok((kind, rest))
}

/// `HOST:PORT` (`[V6]:PORT` for IPv6; an empty host means every interface, for listening forms)
/// to one socket address.
fn resolve(s: &str, hostport: &str, kind: Kind) -> Result<SocketAddr, String> {
    let Some((host, port)) = hostport.rsplit_once(':') else {
        return Err(form_error(s, &format!("`{hostport}` is not HOST:PORT")));
    };
    let port: u16 = port
        .parse()
        .map_err(|_| form_error(s, &format!("`{port}` is not a port number (0-65535)")))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() {
        if matches!(kind, Kind::UdpIn | Kind::TcpIn) {
            return Ok(SocketAddr::from(([0, 0, 0, 0], port)));
        }
        return Err(form_error(s, "a host to send to or connect to is needed"));
    }
    if let Ok(ip) = host.parse::<std::net::IpAddr>() {
        return Ok(SocketAddr::new(ip, port));
    }
    let addrs: Vec<SocketAddr> = (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("`{s}`: cannot resolve host `{host}`: {e}"))?
        .collect();
    addrs
        .iter()
        .find(|a| a.is_ipv4())
        .or(addrs.first())
        .copied()
        .ok_or_else(|| format!("`{s}`: host `{host}` resolves to no address"))
}

/// `serial:PATH:BAUD` (rust-mavlink) or `serial:///PATH[:BAUD]` (MAVSDK); `rest` follows `serial:`.
fn parse_serial(s: &str, rest: &str) -> Result<Endpoint, String> {
    let url = rest.starts_with("//");
    let rest = rest.strip_prefix("//").unwrap_or(rest);
    let (path, baud) = match rest.rsplit_once(':') {
        Some((path, baud)) => {
            let baud: u32 = baud
                .parse()
                .ok()
                .filter(|b| *b > 0)
                .ok_or_else(|| form_error(s, &format!("`{baud}` is not a baud rate")))?;
            (path, baud)
        }
        None if url => (rest, DEFAULT_BAUD),
        None => return Err(form_error(s, "a serial port needs a baud rate")),
    };
    if path.is_empty() {
        return Err(form_error(s, "no serial device given"));
    }
    Ok(Endpoint::Serial {
        path: path.into(),
        baud,
    })
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
            Endpoint::TcpOut(a) => write!(f, "tcpout:{a}"),
            Endpoint::TcpIn(a) => write!(f, "tcpin:{a}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok(s: &str) -> Endpoint {
        Endpoint::parse(s).unwrap_or_else(|e| panic!("{s}: {e}"))
    }

    #[test]
    fn every_form_parses() {
        let a = |s: &str| -> SocketAddr { s.parse().unwrap() };
        assert_eq!(
            ok("udpout:127.0.0.1:14541"),
            Endpoint::UdpOut(a("127.0.0.1:14541"))
        );
        assert_eq!(
            ok("udpin:0.0.0.0:14540"),
            Endpoint::UdpIn(a("0.0.0.0:14540"))
        );
        assert_eq!(ok("udp:0.0.0.0:14540"), Endpoint::UdpIn(a("0.0.0.0:14540")));
        assert_eq!(ok("udp://:14540"), Endpoint::UdpIn(a("0.0.0.0:14540")));
        assert_eq!(
            ok("udp://127.0.0.1:14540"),
            Endpoint::UdpIn(a("127.0.0.1:14540"))
        );
        assert_eq!(ok("udpin://:14540"), Endpoint::UdpIn(a("0.0.0.0:14540")));
        assert_eq!(
            ok("udpout://127.0.0.1:14580"),
            Endpoint::UdpOut(a("127.0.0.1:14580"))
        );
        assert_eq!(
            ok("tcp://127.0.0.1:5760"),
            Endpoint::TcpOut(a("127.0.0.1:5760"))
        );
        assert_eq!(
            ok("tcp:127.0.0.1:5760"),
            Endpoint::TcpOut(a("127.0.0.1:5760"))
        );
        assert_eq!(
            ok("tcpout:127.0.0.1:5760"),
            Endpoint::TcpOut(a("127.0.0.1:5760"))
        );
        assert_eq!(ok("tcpin:0.0.0.0:5760"), Endpoint::TcpIn(a("0.0.0.0:5760")));
        assert_eq!(ok("tcpin://:5760"), Endpoint::TcpIn(a("0.0.0.0:5760")));
        assert_eq!(ok("udpout:[::1]:14541"), Endpoint::UdpOut(a("[::1]:14541")));
        let serial = |p: &str, b| Endpoint::Serial {
            path: p.into(),
            baud: b,
        };
        assert_eq!(
            ok("serial:///dev/ttyUSB0:57600"),
            serial("/dev/ttyUSB0", 57600)
        );
        assert_eq!(
            ok("serial:///dev/ttyACM0"),
            serial("/dev/ttyACM0", DEFAULT_BAUD)
        );
        assert_eq!(
            ok("serial:/dev/ttyACM0:921600"),
            serial("/dev/ttyACM0", 921600)
        );
    }

    #[test]
    fn host_names_resolve_preferring_ipv4() {
        assert_eq!(
            ok("udpout:localhost:14541"),
            Endpoint::UdpOut("127.0.0.1:14541".parse().unwrap())
        );
        assert_eq!(
            ok("tcp://localhost:5760"),
            Endpoint::TcpOut("127.0.0.1:5760".parse().unwrap())
        );
        let e = Endpoint::parse("udpout:no-such-host.invalid:14541").unwrap_err();
        assert!(
            e.contains("cannot resolve host `no-such-host.invalid`"),
            "{e}"
        );
    }

    #[test]
    fn errors_name_the_problem_and_list_the_forms() {
        for (s, what) in [
            ("14541", "no transport given"),
            ("127.0.0.1:14541", "no transport given"),
            ("localhost:14541", "no transport given"),
            ("ftp://1.2.3.4:5", "unknown transport `ftp`"),
            ("ftp:1.2.3.4:5", "unknown transport `ftp`"),
            ("udpout:127.0.0.1", "`127.0.0.1` is not HOST:PORT"),
            ("udpout:127.0.0.1:99999", "`99999` is not a port number"),
            ("udpout::14541", "a host to send to or connect to is needed"),
            ("serial:/dev/ttyUSB0", "a serial port needs a baud rate"),
            ("serial:///dev/ttyUSB0:fast", "`fast` is not a baud rate"),
            ("serial://:57600", "no serial device given"),
        ] {
            let e = Endpoint::parse(s).unwrap_err();
            assert!(e.contains(what), "{s}: {e}");
            assert!(e.contains(ACCEPTED_FORMS), "{s}: {e}");
            assert!(e.starts_with(&format!("`{s}`")), "{s}: {e}");
        }
    }

    #[test]
    fn display_round_trips() {
        for s in [
            "udpout:127.0.0.1:14541",
            "udpin:0.0.0.0:14540",
            "tcpout:127.0.0.1:5760",
            "tcpin:0.0.0.0:5760",
            "serial:/dev/ttyUSB0:57600",
        ] {
            assert_eq!(ok(s).to_string(), s);
            assert_eq!(ok(&ok(s).to_string()), ok(s));
        }
    }
}
