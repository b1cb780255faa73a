//! The live view's web server: one page, and the newest frame to every
//! viewer that wants it.
//!
//! Plain threads on `std::net`, no async runtime: `httparse` reads the
//! request head, `tungstenite` speaks WebSocket on the same socket. Each
//! viewer has its own thread that waits for the next frame and sends the
//! newest one ([`Board`]), so a slow viewer skips frames and nobody else
//! notices; a viewer whose socket takes no bytes for [`WRITE_TIMEOUT`] is cut
//! off. At most [`MAX_VIEWERS`] streams at once; more get `503`.
//!
//! | path | what |
//! |---|---|
//! | `/` | the page (`page.html`, in the binary) |
//! | `/ws` | WebSocket: a `hello` JSON text, then per frame a `state` JSON text and the JPEG as binary |
//! | `/stream.mjpeg` | the same frames as `multipart/x-mixed-replace` (MJPEG) |
//! | `/frame.jpg`, `/state.json` | the newest frame and readouts, once |

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

/// The page, static HTML and JS with no external resources (works offline).
pub const PAGE: &str = include_str!("page.html");

/// Streams served at once; further viewers get `503`.
pub const MAX_VIEWERS: usize = 16;
/// A viewer whose socket accepts nothing for this long is disconnected.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(3);
/// How long a client may take to send its request head.
const READ_TIMEOUT: Duration = Duration::from_secs(5);
/// Largest request head read.
const MAX_HEAD: usize = 8 * 1024;

/// Why the server could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot listen on {addr}: {source}{hint}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
        hint: &'static str,
    },
    #[error("cannot start the view server thread: {0}")]
    Thread(std::io::Error),
}

/// One published frame and the readouts that go with it.
#[derive(Clone, Default)]
pub struct Post {
    pub jpeg: Arc<Vec<u8>>,
    pub state: Arc<String>,
}

/// The newest post and a generation counter that viewers wait on.
#[derive(Default)]
pub struct Board {
    latest: Mutex<(u64, Post)>,
    changed: Condvar,
    stop: AtomicBool,
    /// Streams connected now (WebSocket and MJPEG).
    pub viewers: AtomicUsize,
    /// Streams ever connected.
    pub connections: AtomicUsize,
    /// The `hello` message sent first on every WebSocket.
    hello: Mutex<Arc<String>>,
}

impl Board {
    /// Replaces the newest post and wakes every viewer.
    pub fn publish(&self, post: Post) {
        if let Ok(mut l) = self.latest.lock() {
            l.0 += 1;
            l.1 = post;
        }
        self.changed.notify_all();
    }

    pub fn set_hello(&self, hello: String) {
        if let Ok(mut h) = self.hello.lock() {
            *h = Arc::new(hello);
        }
    }

    fn hello(&self) -> Arc<String> {
        self.hello.lock().map(|h| h.clone()).unwrap_or_default()
    }

    /// The newest post, and its generation (0: none yet).
    pub fn newest(&self) -> (u64, Post) {
        self.latest
            .lock()
            .map(|l| l.clone())
            .unwrap_or((0, Post::default()))
    }

    /// Waits up to `timeout` for a post newer than `seen`.
    fn next_after(&self, seen: u64, timeout: Duration) -> Option<(u64, Post)> {
        let guard = self.latest.lock().ok()?;
        let (guard, _) = self
            .changed
            .wait_timeout_while(guard, timeout, |l| {
                l.0 <= seen && !self.stop.load(Ordering::Acquire)
            })
            .ok()?;
        (guard.0 > seen).then(|| guard.clone())
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }
}

/// The running server; dropping it stops it (viewers are disconnected).
pub struct Server {
    addr: SocketAddr,
    board: Arc<Board>,
    accept: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    /// Listens on `addr` (port 0: any free port) and serves `board`.
    pub fn start(addr: SocketAddr, board: Arc<Board>) -> Result<Self, ServeError> {
        let listener = TcpListener::bind(addr).map_err(|source| ServeError::Bind {
            addr,
            hint: match source.kind() {
                std::io::ErrorKind::AddrInUse => {
                    " (another program, or another mimic --view, uses that port: pass --view HOST:PORT)"
                }
                std::io::ErrorKind::AddrNotAvailable => {
                    " (no interface of this machine has that address)"
                }
                std::io::ErrorKind::PermissionDenied => " (ports below 1024 need privileges)",
                _ => "",
            },
            source,
        })?;
        let bound = listener.local_addr().unwrap_or(addr);
        let b = board.clone();
        let accept = std::thread::Builder::new()
            .name("view-http".into())
            .spawn(move || accept_loop(listener, b))
            .map_err(ServeError::Thread)?;
        Ok(Self {
            addr: bound,
            board,
            accept: Some(accept),
        })
    }

    /// The address served (with the port chosen, for port 0).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.board.stop.store(true, Ordering::Release);
        self.board.changed.notify_all();
        // Wakes the blocking accept; it sees the stop flag and returns.
        let wake = match self.addr {
            SocketAddr::V4(a) if a.ip().is_unspecified() => {
                SocketAddr::from(([127, 0, 0, 1], a.port()))
            }
            SocketAddr::V6(a) if a.ip().is_unspecified() => {
                SocketAddr::from((std::net::Ipv6Addr::LOCALHOST, a.port()))
            }
            a => a,
        };
        let _ = TcpStream::connect_timeout(&wake, Duration::from_millis(200));
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn accept_loop(listener: TcpListener, board: Arc<Board>) {
    for conn in listener.incoming() {
        if board.stopping() {
            break;
        }
        let Ok(stream) = conn else { continue };
        let b = board.clone();
        // A thread per connection: requests are rare (a page load, a
        // stream); a stream's thread lives as long as its viewer.
        let spawned = std::thread::Builder::new()
            .name("view-client".into())
            .spawn(move || {
                if let Err(e) = serve(stream, &b) {
                    tracing::debug!(error = %e, "view client");
                }
            });
        if let Err(e) = spawned {
            tracing::warn!(error = %e, "view: cannot start a client thread");
        }
    }
}

/// A request: its path (without the query) and whether it asks for a WebSocket.
struct Request {
    path: String,
    ws_key: Option<String>,
}

fn read_head(stream: &mut TcpStream) -> std::io::Result<Option<Request>> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = stream.read(&mut chunk)?;
        if n == 0 {
            return Ok(None);
        }
        buf.extend_from_slice(&chunk[..n]);
        let mut headers = [httparse::EMPTY_HEADER; 32];
        let mut req = httparse::Request::new(&mut headers);
        match req.parse(&buf) {
            Ok(httparse::Status::Complete(_)) => {
                if req.method != Some("GET") {
                    return Ok(Some(Request {
                        path: String::new(),
                        ws_key: None,
                    }));
                }
                let path = req.path.unwrap_or("/");
                let path = path.split('?').next().unwrap_or("/").to_string();
                let header = |name: &str| {
                    req.headers
                        .iter()
                        .find(|h| h.name.eq_ignore_ascii_case(name))
                        .and_then(|h| std::str::from_utf8(h.value).ok())
                };
                let upgrade =
                    header("upgrade").is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
                let ws_key = header("sec-websocket-key")
                    .filter(|_| upgrade)
                    .map(str::to_string);
                return Ok(Some(Request { path, ws_key }));
            }
            Ok(httparse::Status::Partial) if buf.len() < MAX_HEAD => continue,
            // Malformed or oversized: answered with 400 by the caller.
            _ => return Ok(None),
        }
    }
}

fn respond(stream: &mut TcpStream, status: &str, kind: &str, body: &[u8]) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)?;
    stream.flush()
}

/// Counts a stream while it lives.
struct Viewer<'a>(&'a Board);

impl<'a> Viewer<'a> {
    fn join(board: &'a Board) -> Option<Self> {
        let n = board.viewers.fetch_add(1, Ordering::AcqRel);
        if n >= MAX_VIEWERS {
            board.viewers.fetch_sub(1, Ordering::AcqRel);
            return None;
        }
        board.connections.fetch_add(1, Ordering::AcqRel);
        Some(Self(board))
    }
}

impl Drop for Viewer<'_> {
    fn drop(&mut self) {
        self.0.viewers.fetch_sub(1, Ordering::AcqRel);
    }
}

fn too_many_viewers(stream: &mut TcpStream) -> std::io::Result<()> {
    respond(
        stream,
        "503 Service Unavailable",
        "text/plain",
        b"too many viewers\n",
    )
}

fn serve(mut stream: TcpStream, board: &Board) -> std::io::Result<()> {
    stream.set_read_timeout(Some(READ_TIMEOUT))?;
    stream.set_write_timeout(Some(WRITE_TIMEOUT))?;
    let _ = stream.set_nodelay(true);
    let Some(req) = read_head(&mut stream)? else {
        if board.stopping() {
            return Ok(());
        }
        return respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"bad request\n",
        );
    };
    match (req.path.as_str(), req.ws_key) {
        (_, _) if board.stopping() => Ok(()),
        // A live stream counts as a viewer while it lasts; past the limit,
        // a 503.
        ("/ws", Some(key)) => match Viewer::join(board) {
            Some(_viewer) => websocket(stream, board, &key),
            None => too_many_viewers(&mut stream),
        },
        ("/stream.mjpeg", _) => match Viewer::join(board) {
            Some(_viewer) => mjpeg(stream, board),
            None => too_many_viewers(&mut stream),
        },
        ("/" | "/index.html", _) => respond(
            &mut stream,
            "200 OK",
            "text/html; charset=utf-8",
            PAGE.as_bytes(),
        ),
        ("/frame.jpg", _) => {
            let (_, post) = board.newest();
            if post.jpeg.is_empty() {
                respond(
                    &mut stream,
                    "503 Service Unavailable",
                    "text/plain",
                    b"no frame yet\n",
                )
            } else {
                respond(&mut stream, "200 OK", "image/jpeg", &post.jpeg)
            }
        }
        ("/state.json", _) => {
            let (_, post) = board.newest();
            let body = if post.state.is_empty() {
                board.hello()
            } else {
                post.state
            };
            respond(&mut stream, "200 OK", "application/json", body.as_bytes())
        }
        _ => respond(&mut stream, "404 Not Found", "text/plain", b"not found\n"),
    }
}

/// How long a stream waits for a frame before looking at the stop flag.
const IDLE: Duration = Duration::from_millis(500);

fn websocket(mut stream: TcpStream, board: &Board, key: &str) -> std::io::Result<()> {
    let accept = tungstenite::handshake::derive_accept_key(key.as_bytes());
    let head = format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
    );
    stream.write_all(head.as_bytes())?;
    // The page never sends anything but a close; frames are only written.
    // A read would block the writer, so the socket is read by nobody and a
    // closed page shows as a failed write.
    let mut ws = tungstenite::WebSocket::from_raw_socket(
        stream.try_clone()?,
        tungstenite::protocol::Role::Server,
        None,
    );
    let io = |e: tungstenite::Error| std::io::Error::other(e.to_string());
    ws.send(tungstenite::Message::text(board.hello().as_str()))
        .map_err(io)?;
    let mut seen = 0;
    while !board.stopping() {
        let Some((gen, post)) = board.next_after(seen, IDLE) else {
            continue;
        };
        seen = gen;
        ws.write(tungstenite::Message::text(post.state.as_str()))
            .map_err(io)?;
        if !post.jpeg.is_empty() {
            ws.write(tungstenite::Message::binary(post.jpeg.to_vec()))
                .map_err(io)?;
        }
        ws.flush().map_err(io)?;
    }
    let _ = ws.close(None);
    let _ = ws.flush();
    let _ = stream.shutdown(Shutdown::Both);
    Ok(())
}

fn mjpeg(mut stream: TcpStream, board: &Board) -> std::io::Result<()> {
    stream.write_all(
        b"HTTP/1.1 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=mimicframe\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
    )?;
    let mut seen = 0;
    while !board.stopping() {
        let Some((gen, post)) = board.next_after(seen, IDLE) else {
            continue;
        };
        seen = gen;
        if post.jpeg.is_empty() {
            continue;
        }
        let part = format!(
            "--mimicframe\r\nContent-Type: image/jpeg\r\nContent-Length: {}\r\n\r\n",
            post.jpeg.len()
        );
        stream.write_all(part.as_bytes())?;
        stream.write_all(&post.jpeg)?;
        stream.write_all(b"\r\n")?;
        stream.flush()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(addr: SocketAddr, req: &[u8]) -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
        s.write_all(req).unwrap();
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        String::from_utf8_lossy(&out).into_owned()
    }

    #[test]
    fn serves_the_page_frames_and_refuses_nonsense() {
        let board = Arc::new(Board::default());
        let server = Server::start("127.0.0.1:0".parse().unwrap(), board.clone()).unwrap();
        let addr = server.addr();
        let page = get(addr, b"GET / HTTP/1.1\r\nHost: x\r\n\r\n");
        assert!(
            page.starts_with("HTTP/1.1 200 OK") && page.contains("<canvas"),
            "{page}"
        );
        assert!(get(addr, b"GET /frame.jpg HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 503"));
        board.publish(Post {
            jpeg: Arc::new(vec![0xff, 0xd8, 1, 2, 3]),
            state: Arc::new("{\"seq\":7}".into()),
        });
        let state = get(addr, b"GET /state.json?x=1 HTTP/1.1\r\n\r\n");
        assert!(state.ends_with("{\"seq\":7}"), "{state}");
        assert!(get(addr, b"GET /nope HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 404"));
        assert!(get(addr, b"POST / HTTP/1.1\r\n\r\n").starts_with("HTTP/1.1 404"));
        assert!(get(addr, b"\x00\x01garbage\r\n\r\n").starts_with("HTTP/1.1 400"));
        let too_long = [b"GET /".as_slice(), &vec![b'a'; 10_000]].concat();
        assert!(get(addr, &too_long).starts_with("HTTP/1.1 400"));
    }

    #[test]
    fn a_port_in_use_is_one_clear_error() {
        let taken = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = taken.local_addr().unwrap();
        let e = Server::start(addr, Arc::new(Board::default()))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.starts_with(&format!("cannot listen on {addr}: ")) && e.contains("--view HOST:PORT"),
            "{e}"
        );
    }

    #[test]
    fn a_websocket_viewer_gets_hello_then_the_newest_frames() {
        let board = Arc::new(Board::default());
        board.set_hello("{\"type\":\"hello\"}".into());
        let server = Server::start("127.0.0.1:0".parse().unwrap(), board.clone()).unwrap();
        let (mut ws, _) =
            tungstenite::client::connect(format!("ws://{}/ws", server.addr())).unwrap();
        let hello = ws.read().unwrap();
        assert_eq!(hello.to_text().unwrap(), "{\"type\":\"hello\"}");
        // Wait until the viewer's thread is waiting, then post two frames
        // quickly: it may skip the first, never reorder them.
        assert!(crate::engine::transport::poll_until(
            Duration::from_secs(5),
            || { board.viewers.load(Ordering::Acquire) == 1 }
        ));
        for i in 1..=2u8 {
            board.publish(Post {
                jpeg: Arc::new(vec![i]),
                state: Arc::new(format!("{{\"seq\":{i}}}")),
            });
        }
        let mut last = 0;
        while last < 2 {
            let state = ws.read().unwrap();
            let n: u8 = state.to_text().unwrap()[7..8].parse().unwrap();
            let jpeg = ws.read().unwrap().into_data();
            assert_eq!(jpeg.as_ref(), [n]);
            assert!(n > last);
            last = n;
        }
        drop(ws);
        drop(server);
        assert_eq!(board.connections.load(Ordering::Acquire), 1);
    }
}
