//! MAVLink UDP endpoints in rust-mavlink's address form (`udpout:HOST:PORT`, `udpin:HOST:PORT`).

use std::net::SocketAddr;

use serde::Serialize;

/// A MAVLink UDP endpoint in rust-mavlink's address form.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Endpoint {
    /// We send to this address (the vehicle listens there).
    UdpOut(SocketAddr),
    /// We listen on this address (the vehicle sends to it).
    UdpIn(SocketAddr),
}

impl Endpoint {
    pub fn parse(s: &str) -> Result<Self, String> {
        let (kind, addr) = s.split_once(':').ok_or_else(|| {
            format!("`{s}` is not of the form udpout:HOST:PORT or udpin:HOST:PORT")
        })?;
        let addr: SocketAddr = addr
            .parse()
            .map_err(|e| format!("`{addr}` is not a HOST:PORT socket address ({e})"))?;
        match kind {
            "udpout" => Ok(Endpoint::UdpOut(addr)),
            "udpin" => Ok(Endpoint::UdpIn(addr)),
            other => Err(format!("unknown transport `{other}` (use udpout or udpin)")),
        }
    }
    pub fn addr(&self) -> SocketAddr {
        match self {
            Endpoint::UdpOut(a) | Endpoint::UdpIn(a) => *a,
        }
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
        }
    }
}
