//! The learner's accept loop: a cap on open connections and a handshake deadline.
//!
//! tonic serves whatever connections it is handed and keeps each until the peer closes it.
//! A peer that opens a TCP connection and never speaks holds a socket, a file descriptor and a
//! task for ever: 21,000 of them exhausted the learner's descriptors and the next checkpoint
//! write failed. HTTP/2 keepalive does not help, since it starts only once the connection is
//! up. So every accepted connection here
//! - takes one of `max_connections` permits (when none is free the new connection is closed at
//!   once, so the backlog cannot pile up either), and
//! - must deliver its first [`HANDSHAKE_BYTES`] bytes (the HTTP/2 preface, or a TLS
//!   ClientHello) within `handshake`, or it is closed.
//!
//! Connections that pass are then watched by HTTP/2 keepalive (`service::server_builder`).

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};
use tokio_stream::wrappers::ReceiverStream;
use tonic::transport::server::{Connected, TcpConnectInfo};

/// Bytes a new connection must send before its handshake deadline: the HTTP/2 client preface
/// is 24 bytes, a TLS ClientHello more.
pub const HANDSHAKE_BYTES: usize = 24;

/// Connection limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectionLimits {
    /// Most connections open at once.
    pub max_connections: usize,
    /// Time a new connection has to send its first [`HANDSHAKE_BYTES`] bytes.
    pub handshake: Duration,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        Self {
            max_connections: 512,
            handshake: Duration::from_secs(10),
        }
    }
}

/// Counters of the accept loop.
#[derive(Debug, Default)]
pub struct ConnectionStats {
    /// Connections accepted and handed to the server.
    pub accepted: AtomicU64,
    /// Connections closed at once because every permit was taken.
    pub refused_full: AtomicU64,
    /// Connections closed because they did not complete their handshake in time.
    pub timed_out: AtomicU64,
}

/// One accepted connection: the socket, its permit, and the handshake deadline until enough
/// bytes arrived.
#[derive(Debug)]
pub struct GuardedConn {
    inner: TcpStream,
    _permit: OwnedSemaphorePermit,
    deadline: Option<Pin<Box<tokio::time::Sleep>>>,
    received: usize,
    stats: Arc<ConnectionStats>,
}

impl Connected for GuardedConn {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

impl AsyncRead for GuardedConn {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        if let Some(d) = this.deadline.as_mut()
            && d.as_mut().poll(cx).is_ready()
        {
            this.deadline = None;
            this.stats.timed_out.fetch_add(1, Ordering::Relaxed);
            return Poll::Ready(Err(io::Error::new(
                io::ErrorKind::TimedOut,
                "the peer did not complete its handshake in time",
            )));
        }
        let before = buf.filled().len();
        let r = Pin::new(&mut this.inner).poll_read(cx, buf);
        if let Poll::Ready(Ok(())) = &r {
            this.received += buf.filled().len() - before;
            if this.received >= HANDSHAKE_BYTES {
                this.deadline = None;
            }
        }
        r
    }
}

impl AsyncWrite for GuardedConn {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write(cx, buf)
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

/// The guarded stream of connections of `listener`, for `serve_with_incoming*`, and its
/// counters. Runs its accept loop on the current tokio runtime until the stream is dropped.
pub fn guarded_incoming(
    listener: TcpListener,
    limits: ConnectionLimits,
) -> (
    ReceiverStream<Result<GuardedConn, io::Error>>,
    Arc<ConnectionStats>,
) {
    let (tx, rx) = mpsc::channel(16);
    let stats = Arc::new(ConnectionStats::default());
    let permits = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let st = Arc::clone(&stats);
    tokio::spawn(async move {
        let mut last_full_log: Option<Instant> = None;
        loop {
            let accepted = tokio::select! {
                a = listener.accept() => a,
                () = tx.closed() => break,
            };
            let (sock, peer) = match accepted {
                Ok(x) => x,
                Err(e) => {
                    // Out of descriptors (EMFILE) and the like: wait a little, keep serving.
                    tracing::warn!("accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            };
            let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
                st.refused_full.fetch_add(1, Ordering::Relaxed);
                // One line per 10 s at most, however many are refused.
                if last_full_log.is_none_or(|t| t.elapsed() > Duration::from_secs(10)) {
                    last_full_log = Some(Instant::now());
                    tracing::warn!(
                        %peer,
                        refused = st.refused_full.load(Ordering::Relaxed),
                        "{} connections open (--max-connections): closing new ones",
                        limits.max_connections
                    );
                }
                drop(sock);
                continue;
            };
            let _ = sock.set_nodelay(true);
            st.accepted.fetch_add(1, Ordering::Relaxed);
            let conn = GuardedConn {
                inner: sock,
                _permit: permit,
                deadline: Some(Box::pin(tokio::time::sleep(limits.handshake))),
                received: 0,
                stats: Arc::clone(&st),
            };
            if tx.send(Ok(conn)).await.is_err() {
                break;
            }
        }
    });
    (ReceiverStream::new(rx), stats)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncWriteExt;
    use tokio_stream::StreamExt;

    #[tokio::test]
    async fn silent_connections_are_closed_and_the_cap_holds() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let limits = ConnectionLimits {
            max_connections: 2,
            handshake: Duration::from_millis(200),
        };
        let (mut incoming, stats) = guarded_incoming(listener, limits);
        // Two silent clients take both permits; a third is closed at once.
        let _a = TcpStream::connect(addr).await.unwrap();
        let _b = TcpStream::connect(addr).await.unwrap();
        let mut ca = incoming.next().await.unwrap().unwrap();
        let cb = incoming.next().await.unwrap().unwrap();
        let mut c = TcpStream::connect(addr).await.unwrap();
        let mut byte = [0u8; 1];
        let n = tokio::time::timeout(
            Duration::from_secs(5),
            tokio::io::AsyncReadExt::read(&mut c, &mut byte),
        )
        .await
        .unwrap()
        .unwrap_or(0);
        assert_eq!(n, 0, "the third connection is closed");
        assert_eq!(stats.refused_full.load(Ordering::Relaxed), 1);
        // The silent ones time out on their first read.
        let mut buf = [0u8; 64];
        let e = tokio::io::AsyncReadExt::read(&mut ca, &mut buf)
            .await
            .unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
        drop(ca);
        drop(cb);
        assert!(stats.timed_out.load(Ordering::Relaxed) >= 1);
        // With the permits back, a client that speaks stays connected past the deadline.
        let mut d = TcpStream::connect(addr).await.unwrap();
        let mut cd = incoming.next().await.unwrap().unwrap();
        d.write_all(&[7u8; HANDSHAKE_BYTES]).await.unwrap();
        let mut got = 0;
        while got < HANDSHAKE_BYTES {
            got += tokio::io::AsyncReadExt::read(&mut cd, &mut buf[got..])
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        d.write_all(b"later").await.unwrap();
        let n = tokio::io::AsyncReadExt::read(&mut cd, &mut buf)
            .await
            .unwrap();
        assert_eq!(&buf[..n], b"later");
    }
}
