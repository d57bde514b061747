//! UDP datagrams for the arm controller, fire and forget.

use std::net::{ToSocketAddrs, UdpSocket};

use super::{FrameOutput, Sink, SinkError};

/// UDP: one datagram per frame holding its JSON record (the arm controller's socket). A
/// datagram carries at most 65 507 bytes (about 150 buds); a larger record keeps its
/// highest-scoring buds (the list is halved until it fits), so a UDP consumer sees the
/// frame's best buds rather than nothing.
///
/// Fire and forget: the socket is not connected, so a controller that is not listening (an
/// ICMP port unreachable) or a network that is down loses those datagrams and nothing else.
/// Send errors are counted ([`Udp::send_errors`]) and logged at the 1st, 10th, 100th, ..
/// error, never returned: the service and its other sinks go on.
pub struct Udp {
    socket: UdpSocket,
    dest: std::net::SocketAddr,
    target: String,
    buf: Vec<u8>,
    send_errors: u64,
}

/// Largest UDP payload over IPv4.
pub const MAX_DATAGRAM: usize = 65_507;

impl Udp {
    /// A sink sending to `addr` (`HOST:PORT`).
    pub fn connect(addr: &str) -> Result<Self, SinkError> {
        let target = format!("udp:{addr}");
        let io = |source| SinkError::Io {
            target: target.clone(),
            source,
        };
        let dest = addr
            .to_socket_addrs()
            .map_err(io)?
            .next()
            .ok_or_else(|| SinkError::Spec(target.clone()))?;
        let bind = if dest.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        };
        let socket = UdpSocket::bind(bind).map_err(io)?;
        Ok(Self {
            socket,
            dest,
            target,
            buf: Vec::with_capacity(MAX_DATAGRAM),
            send_errors: 0,
        })
    }

    /// Datagrams that could not be sent so far.
    pub fn send_errors(&self) -> u64 {
        self.send_errors
    }
}

impl Sink for Udp {
    fn emit(&mut self, frame: &FrameOutput) -> Result<(), SinkError> {
        let mut record = std::borrow::Cow::Borrowed(&frame.record);
        loop {
            self.buf.clear();
            serde_json::to_writer(&mut self.buf, &*record).expect("records serialise");
            if self.buf.len() <= MAX_DATAGRAM || record.buds.is_empty() {
                break;
            }
            let n = record.buds.len() / 2;
            record.to_mut().buds.truncate(n);
        }
        if let Err(e) = self.socket.send_to(&self.buf, self.dest) {
            self.send_errors += 1;
            let n = self.send_errors;
            if super::worth_logging(n) {
                tracing::warn!(target = %self.target, error = %e, errors = n, "datagram not sent");
            }
        }
        Ok(())
    }
}

impl Drop for Udp {
    fn drop(&mut self) {
        if self.send_errors > 0 {
            tracing::warn!(target = %self.target, errors = self.send_errors, "datagrams not sent in all");
        }
    }
}
