//! The live view: a Foxglove WebSocket server (the Foxglove SDK's) streaming what a
//! [`crate::RecordingWriter`] writes while it writes it ([`crate::RecordingWriter::tee`]), so
//! that the Foxglove app (`Open connection`, `Foxglove WebSocket`, the printed URL) watches a
//! long run as it goes. A client that falls behind loses the oldest messages; the run never
//! waits for it.

use std::net::SocketAddr;
use std::sync::Arc;

/// The default address: loopback only, Foxglove's usual port.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// Why the live view could not start.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The address is not `HOST:PORT`.
    #[error("live view: `{address}` is not an address HOST:PORT (e.g. {DEFAULT_ADDRESS})")]
    Address {
        /// What was given.
        address: String,
    },
    /// The server did not start (the port taken, say).
    #[error("live view: cannot serve on {address}: {reason}")]
    Start {
        /// The address.
        address: String,
        /// What the Foxglove SDK said.
        reason: String,
    },
}

/// A running live view.
#[derive(Debug)]
pub struct LiveServer {
    context: Arc<foxglove::Context>,
    handle: Option<foxglove::WebSocketServerHandle>,
    address: SocketAddr,
    subscribe_wait: std::time::Duration,
}

/// Longest a new channel waits for a connected viewer's subscription ([`LiveServer::sink`]): a
/// viewer subscribes within milliseconds to what it shows; the Foxglove app does not subscribe
/// to channels no panel shows, and each of those then costs this once.
pub const SUBSCRIBE_WAIT: std::time::Duration = std::time::Duration::from_millis(500);

impl LiveServer {
    /// Serves the Foxglove WebSocket protocol on `address` (`HOST:PORT`; port 0 picks a free
    /// one, see [`LiveServer::address`]).
    pub fn start(address: &str) -> Result<Self, LiveError> {
        let parsed: SocketAddr = address.parse().map_err(|_| LiveError::Address {
            address: address.to_owned(),
        })?;
        let context = foxglove::Context::new();
        let handle = context
            .websocket_server()
            .name("gyrocal")
            .bind(parsed.ip().to_string(), parsed.port())
            .start_blocking()
            .map_err(|e| LiveError::Start {
                address: address.to_owned(),
                reason: e.to_string(),
            })?;
        let address = SocketAddr::new(parsed.ip(), handle.port());
        Ok(Self {
            context,
            handle: Some(handle),
            address,
            subscribe_wait: std::time::Duration::ZERO,
        })
    }

    /// The context whose channels the server streams: give it to
    /// [`crate::RecordingWriter::tee`].
    pub fn context(&self) -> Arc<foxglove::Context> {
        self.context.clone()
    }

    /// The writers' live copy ([`crate::RecordingWriter::tee`]): the context, and once
    /// [`LiveServer::wait_for_viewer`] has seen a viewer, [`SUBSCRIBE_WAIT`] for each new
    /// channel's subscription, so that the viewer gets every channel's first messages.
    pub fn sink(&self) -> crate::LiveSink {
        crate::LiveSink {
            context: self.context.clone(),
            subscribe_wait: self.subscribe_wait,
        }
    }

    /// Where it listens.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Waits until a viewer has connected, or `timeout` has passed, or a stop is requested
    /// (Ctrl-C); returns whether one is connected.
    pub fn wait_for_viewer(&mut self, timeout: std::time::Duration) -> bool {
        let until = std::time::Instant::now() + timeout;
        let connected = || self.handle.as_ref().is_some_and(|h| h.client_count() > 0);
        while !connected()
            && std::time::Instant::now() < until
            && !gyrocal_output::interrupt::requested()
        {
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let seen = connected();
        if seen {
            self.subscribe_wait = SUBSCRIBE_WAIT;
        }
        seen
    }

    /// The `ws://` URL to open in Foxglove.
    pub fn url(&self) -> String {
        format!("ws://{}", self.address)
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
    }
}
