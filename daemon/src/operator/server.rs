//! The operator socket's server: binding with mode 0600, the accept thread, one thread per connection, and the hand-off of each request to the main thread.

use std::collections::HashMap;
use std::fs;
use std::io::{self, Read, Write};
use std::net::Shutdown;
use std::os::fd::AsRawFd;
use std::os::unix::fs::{DirBuilderExt, FileTypeExt, MetadataExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::{self, JoinHandle};
use std::time::Duration;

use super::{ABANDONED, OperatorError, OperatorRequest, PendingRequest, ServerOptions, WAITING, error_line};

/// `sizeof(sockaddr_un.sun_path)` on Linux: a socket path has at most 107 bytes plus the NUL.
pub(crate) const SUN_PATH_MAX: usize = 108;

/// How often the accept thread looks at its stop flag while no client connects.
const ACCEPT_POLL_MS: i32 = 50;

/// How long a reply write may take before the client is given up (it does not read).
const WRITE_TIMEOUT: Duration = Duration::from_secs(1);

/// Counters of what the server has seen (for tests and the daemon's summary).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ServerStats {
    /// Connections served.
    pub connections: u64,
    /// Connections turned away because [`ServerOptions::max_connections`] were open.
    pub connections_refused: u64,
    /// Requests handed to the main thread.
    pub requests: u64,
    /// Lines answered with an error before reaching the main thread (bad JSON, unknown command, non-UTF-8, …).
    pub malformed: u64,
    /// Requests the main thread did not answer in time.
    pub timeouts: u64,
    /// Connection threads that panicked (caught: the client got an error line and the server went on).
    pub panics: u64,
}

#[derive(Debug, Default)]
struct Counters {
    connections: AtomicU64,
    connections_refused: AtomicU64,
    requests: AtomicU64,
    malformed: AtomicU64,
    timeouts: AtomicU64,
    panics: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> ServerStats {
        ServerStats {
            connections: self.connections.load(Ordering::Relaxed),
            connections_refused: self.connections_refused.load(Ordering::Relaxed),
            requests: self.requests.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            timeouts: self.timeouts.load(Ordering::Relaxed),
            panics: self.panics.load(Ordering::Relaxed),
        }
    }
}

/// What the accept thread and the connection threads share.
#[derive(Debug)]
struct Shared {
    options: ServerOptions,
    counters: Counters,
    /// Connections open now (the bound is checked against it).
    active: AtomicUsize,
    /// A clone of every open connection, so shutting down can wake their blocked reads.
    open: Mutex<HashMap<u64, UnixStream>>,
}

/// The operator API's server. Dropping it stops the accept thread, closes every connection, joins their threads
/// (a connection waiting for the main thread's answer ends when that wait does, at most twice the answer
/// timeout) and removes the socket file (if it is still this server's).
#[derive(Debug)]
pub struct OperatorServer {
    path: PathBuf,
    /// The socket file's (device, inode), so drop never removes a file another process put there since.
    file_id: (u64, u64),
    stop: Arc<AtomicBool>,
    shared: Arc<Shared>,
    accept: Option<JoinHandle<()>>,
}

impl OperatorServer {
    /// Binds `path` with [`ServerOptions::default`]; see [`OperatorServer::bind_with`].
    pub fn bind(path: &Path) -> Result<(OperatorServer, Receiver<PendingRequest>), OperatorError> {
        Self::bind_with(path, ServerOptions::default())
    }

    /// Binds `path` (its directory must exist) and spawns the accept thread; the receiver yields every request
    /// for the main thread.
    ///
    /// Mode 0600 before anyone can connect: the socket is bound inside a fresh private directory (mode 0700)
    /// next to `path`, chmodded to 0600 there, and only then hard-linked to `path` (no window in which it is
    /// reachable with the umask's mode; `link` also refuses to replace a file that appeared meanwhile). A socket
    /// file at `path` with no listener (a crashed daemon's) is replaced; a live one is refused: "another hvla
    /// is running (…)"; anything that is not a socket is left alone and refused.
    pub fn bind_with(
        path: &Path,
        options: ServerOptions,
    ) -> Result<(OperatorServer, Receiver<PendingRequest>), OperatorError> {
        // Absolute, so the file removed on drop is the one bound even if the daemon changes directory meanwhile.
        let path = &std::path::absolute(path).map_err(|source| OperatorError::Io {
            what: "cannot resolve the operator socket path".to_owned(),
            path: path.to_path_buf(),
            source,
        })?;
        if path.file_name().is_none() {
            return Err(OperatorError::NoFileName(path.to_path_buf()));
        }
        let dir = match path.parent() {
            Some(dir) if !dir.as_os_str().is_empty() => dir,
            _ => Path::new("."),
        };
        if !dir.is_dir() {
            return Err(OperatorError::NoDirectory(dir.to_path_buf()));
        }
        let bytes = path.as_os_str().len();
        if bytes >= SUN_PATH_MAX {
            return Err(OperatorError::PathTooLong { path: path.to_path_buf(), bytes });
        }
        clear_stale(path)?;

        let private = PrivateDir::create(dir)?;
        let temp = private.dir.join("s");
        if temp.as_os_str().len() >= SUN_PATH_MAX {
            return Err(OperatorError::PathTooLong { path: path.to_path_buf(), bytes });
        }
        let io_err = |what: &str, p: &Path| {
            let what = what.to_owned();
            let p = p.to_path_buf();
            move |source| OperatorError::Io { what, path: p, source }
        };
        let listener = UnixListener::bind(&temp).map_err(io_err("cannot bind the operator socket", &temp))?;
        fs::set_permissions(&temp, fs::Permissions::from_mode(0o600))
            .map_err(io_err("cannot set mode 0600 on the operator socket", &temp))?;
        // Non-blocking, so a connection that vanished between poll and accept cannot block the accept thread.
        listener.set_nonblocking(true).map_err(io_err("cannot configure the operator socket", &temp))?;
        match fs::hard_link(&temp, path) {
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                // Another daemon won a race for the path since `clear_stale`.
                return Err(match UnixStream::connect(path) {
                    Ok(_) => OperatorError::AlreadyRunning(path.to_path_buf()),
                    Err(_) => OperatorError::Io {
                        what: "another file appeared while binding (start hvla again)".to_owned(),
                        path: path.to_path_buf(),
                        source: e,
                    },
                });
            }
            // A filesystem without hard links: rename is atomic too, it just would not refuse a file that
            // appeared since the liveness check.
            Err(_) => fs::rename(&temp, path).map_err(io_err("cannot put the operator socket at", path))?,
        }
        drop(private);
        let meta = fs::symlink_metadata(path).map_err(io_err("cannot read back the operator socket", path))?;
        let file_id = (meta.dev(), meta.ino());

        // One slot per connection: each has at most one request outstanding, so a full channel means the main
        // thread is stuck, and the connection says so rather than waiting.
        let (tx, rx) = mpsc::sync_channel(options.max_connections.max(1));
        let stop = Arc::new(AtomicBool::new(false));
        let shared = Arc::new(Shared {
            options,
            counters: Counters::default(),
            active: AtomicUsize::new(0),
            open: Mutex::new(HashMap::new()),
        });
        let accept = {
            let stop = Arc::clone(&stop);
            let shared = Arc::clone(&shared);
            thread::Builder::new()
                .name("hvla-operator".to_owned())
                .spawn(move || {
                    // A panic in the accept loop must not leave the socket file with nobody answering: start it
                    // again (its worker list is lost, but each connection thread still ends on its own).
                    while crate::panic_guard::guarded("operator accept", || accept_loop(&listener, &stop, &shared, &tx))
                        .is_none()
                    {
                        shared.counters.panics.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .map_err(|source| {
                    let _ = fs::remove_file(path);
                    OperatorError::Io {
                        what: "cannot start the operator API's thread for".to_owned(),
                        path: path.to_path_buf(),
                        source,
                    }
                })?
        };
        let server = OperatorServer { path: path.to_path_buf(), file_id, stop, shared, accept: Some(accept) };
        Ok((server, rx))
    }

    /// Where the socket is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What the server has seen so far.
    pub fn stats(&self) -> ServerStats {
        self.shared.counters.snapshot()
    }

    /// Connections open now.
    pub fn open_connections(&self) -> usize {
        self.shared.active.load(Ordering::Acquire)
    }
}

impl Drop for OperatorServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(accept) = self.accept.take() {
            // The accept thread closes and joins the connections; a panic there has nothing left to clean up.
            let _ = accept.join();
        }
        // Only our own file: a later daemon may have bound the path after ours was removed by hand.
        if let Ok(meta) = fs::symlink_metadata(&self.path)
            && (meta.dev(), meta.ino()) == self.file_id
        {
            let _ = fs::remove_file(&self.path);
        }
    }
}

/// Removes a socket file nobody listens on; refuses a live one and anything that is not a socket.
fn clear_stale(path: &Path) -> Result<(), OperatorError> {
    let meta = match fs::symlink_metadata(path) {
        Ok(meta) => meta,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(()),
        Err(source) => {
            return Err(OperatorError::Io { what: "cannot look at".to_owned(), path: path.to_path_buf(), source });
        }
    };
    if !meta.file_type().is_socket() {
        return Err(OperatorError::NotASocket(path.to_path_buf()));
    }
    match UnixStream::connect(path) {
        Ok(_) => Err(OperatorError::AlreadyRunning(path.to_path_buf())),
        Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => match fs::remove_file(path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
            Err(source) => Err(OperatorError::Io {
                what: "cannot remove the stale operator socket".to_owned(),
                path: path.to_path_buf(),
                source,
            }),
        },
        Err(source) => Err(OperatorError::Io {
            what: "cannot tell whether another hvla listens on".to_owned(),
            path: path.to_path_buf(),
            source,
        }),
    }
}

/// A mode-0700 directory for binding the socket before it gets its mode; removed (with the temporary name) on
/// drop, on every path out of `bind_with`.
struct PrivateDir {
    dir: PathBuf,
}

impl PrivateDir {
    fn create(parent: &Path) -> Result<PrivateDir, OperatorError> {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let mut last_error = None;
        // A few names: one may be left by a crashed daemon of the same pid, or used by another server of ours.
        for _ in 0..8 {
            let n = NEXT.fetch_add(1, Ordering::Relaxed);
            let dir = parent.join(format!(".hvla-{:x}-{n:x}", std::process::id()));
            match fs::DirBuilder::new().mode(0o700).create(&dir) {
                Ok(()) => return Ok(PrivateDir { dir }),
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => last_error = Some(e),
                Err(source) => {
                    return Err(OperatorError::Io {
                        what: "cannot create a private directory for the operator socket in".to_owned(),
                        path: parent.to_path_buf(),
                        source,
                    });
                }
            }
        }
        Err(OperatorError::Io {
            what: "cannot create a private directory for the operator socket (remove stale .hvla-* entries) in"
                .to_owned(),
            path: parent.to_path_buf(),
            source: last_error.unwrap_or_else(|| io::Error::other("no free name")),
        })
    }
}

impl Drop for PrivateDir {
    fn drop(&mut self) {
        let _ = fs::remove_file(self.dir.join("s"));
        let _ = fs::remove_dir(&self.dir);
    }
}

/// Waits up to [`ACCEPT_POLL_MS`] for the listener to become readable (a pending connection).
fn wait_readable(listener: &UnixListener) {
    let mut fds = libc::pollfd { fd: listener.as_raw_fd(), events: libc::POLLIN, revents: 0 };
    // SAFETY: `fds` is one valid, initialized pollfd that lives across the call (nfds = 1), and its fd belongs to
    // `listener`, which is borrowed for the call, so it stays open. poll only writes `revents`.
    let _ = unsafe { libc::poll(&mut fds, 1, ACCEPT_POLL_MS) };
}

fn accept_loop(listener: &UnixListener, stop: &AtomicBool, shared: &Arc<Shared>, tx: &SyncSender<PendingRequest>) {
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    let mut next_id = 0u64;
    while !stop.load(Ordering::Acquire) {
        wait_readable(listener);
        match listener.accept() {
            Ok((stream, _)) => {
                next_id += 1;
                if let Some(worker) = serve(stream, next_id, shared, tx) {
                    workers.push(worker);
                }
            }
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted) => {}
            // Out of file descriptors and the like: the listener stays readable, so pause instead of spinning.
            Err(_) => thread::sleep(Duration::from_millis(ACCEPT_POLL_MS as u64)),
        }
        workers.retain(|w| !w.is_finished());
    }
    // Wake every connection blocked in a read; each ends after at most its pending answer's wait.
    for stream in shared.open.lock().unwrap_or_else(PoisonError::into_inner).values() {
        let _ = stream.shutdown(Shutdown::Both);
    }
    for worker in workers {
        let _ = worker.join();
    }
}

/// Starts a connection's thread, or tells the client why not and closes it.
fn serve(
    mut stream: UnixStream,
    id: u64,
    shared: &Arc<Shared>,
    tx: &SyncSender<PendingRequest>,
) -> Option<JoinHandle<()>> {
    // Accepted sockets do not inherit the listener's O_NONBLOCK on Linux; say so explicitly, as the reader relies
    // on blocking reads with timeouts.
    let configured = stream.set_nonblocking(false).is_ok()
        && stream.set_write_timeout(Some(WRITE_TIMEOUT)).is_ok()
        && stream.set_read_timeout(Some(shared.options.idle_timeout.max(Duration::from_millis(1)))).is_ok();
    if !configured {
        return None;
    }
    let max = shared.options.max_connections;
    if shared.active.load(Ordering::Acquire) >= max {
        shared.counters.connections_refused.fetch_add(1, Ordering::Relaxed);
        let _ = send_line(
            &mut stream,
            &error_line(&format!(
                "too many operator connections ({max} open); close one (an idle `hvla ctl` or monitor) and retry"
            )),
        );
        return None;
    }
    let Ok(clone) = stream.try_clone() else {
        let _ = send_line(&mut stream, &error_line("the daemon is out of file descriptors; retry later"));
        return None;
    };
    shared.active.fetch_add(1, Ordering::AcqRel);
    shared.open.lock().unwrap_or_else(PoisonError::into_inner).insert(id, clone);
    shared.counters.connections.fetch_add(1, Ordering::Relaxed);
    let guard = ConnectionGuard { id, shared: Arc::clone(shared) };
    let tx = tx.clone();
    let spawned = thread::Builder::new().name("hvla-operator-conn".to_owned()).spawn(move || {
        let guard = guard;
        let mut stream = stream;
        // A panic answering one client ends that connection (with a line saying so), not the API. The stream and
        // buffers it was using are dropped with the thread.
        if crate::panic_guard::guarded("operator connection", || connection(&mut stream, &guard.shared, &tx)).is_none()
        {
            guard.shared.counters.panics.fetch_add(1, Ordering::Relaxed);
            let _ = send_line(
                &mut stream,
                &error_line("the daemon failed answering this connection (a bug: see its log); connect again"),
            );
        }
    });
    // A failed spawn drops the closure, and with it the guard (the count and registry entry) and the stream.
    spawned.ok()
}

/// Frees a connection's slot however its thread ends (including a panic).
struct ConnectionGuard {
    id: u64,
    shared: Arc<Shared>,
}

impl Drop for ConnectionGuard {
    fn drop(&mut self) {
        self.shared.open.lock().unwrap_or_else(PoisonError::into_inner).remove(&self.id);
        self.shared.active.fetch_sub(1, Ordering::AcqRel);
    }
}

fn send_line(stream: &mut UnixStream, line: &str) -> io::Result<()> {
    let mut bytes = Vec::with_capacity(line.len() + 1);
    bytes.extend_from_slice(line.as_bytes());
    bytes.push(b'\n');
    stream.write_all(&bytes)
}

/// One connection: read lines, answer each, until EOF, an error, an over-long line or the idle timeout.
fn connection(stream: &mut UnixStream, shared: &Shared, tx: &SyncSender<PendingRequest>) {
    let max_line = shared.options.max_line_bytes;
    let mut buf: Vec<u8> = Vec::with_capacity(256);
    let mut chunk = [0u8; 1024];
    // Where the newline search resumes, so a line trickled in byte by byte is not rescanned from its start.
    let mut scanned = 0usize;
    loop {
        while let Some(pos) = buf[scanned..].iter().position(|&b| b == b'\n').map(|p| p + scanned) {
            let line: Vec<u8> = buf.drain(..=pos).collect();
            scanned = 0;
            let line = &line[..line.len() - 1];
            if line.len() > max_line {
                shared.counters.malformed.fetch_add(1, Ordering::Relaxed);
                let _ = send_line(stream, &too_long(max_line));
                return;
            }
            if shared.options.panic_on_line.is_some_and(|l| l.as_bytes() == line) {
                panic!("test hook: ServerOptions::panic_on_line");
            }
            if let Some(reply) = answer_line(line, shared, tx)
                && send_line(stream, &reply).is_err()
            {
                return;
            }
        }
        scanned = buf.len();
        if buf.len() > max_line {
            shared.counters.malformed.fetch_add(1, Ordering::Relaxed);
            let _ = send_line(stream, &too_long(max_line));
            return;
        }
        match stream.read(&mut chunk) {
            // EOF: a partial line is dropped unacted (the client went away mid-request).
            Ok(0) => return,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                let idle_s = shared.options.idle_timeout.as_secs_f64();
                let _ = send_line(
                    stream,
                    &error_line(&format!(
                        "no request for {idle_s} s; closing the connection (connect again to send more)"
                    )),
                );
                return;
            }
            Err(_) => return,
        }
    }
}

fn too_long(max_line: usize) -> String {
    error_line(&format!(
        "request line longer than {max_line} bytes; closing the connection (send one JSON object per line, e.g. \
         {{\"cmd\":\"status\"}})"
    ))
}

/// The reply line for one request line, or None for a blank line.
fn answer_line(line: &[u8], shared: &Shared, tx: &SyncSender<PendingRequest>) -> Option<String> {
    let malformed = |text: String| {
        shared.counters.malformed.fetch_add(1, Ordering::Relaxed);
        Some(error_line(&text))
    };
    let text = match std::str::from_utf8(line) {
        Ok(text) => text.trim(),
        Err(e) => {
            return malformed(format!(
                "the request is not UTF-8 text (bad byte at offset {}); send one JSON object per line, e.g. \
                 {{\"cmd\":\"status\"}}",
                e.valid_up_to()
            ));
        }
    };
    if text.is_empty() {
        return None;
    }
    let request = match OperatorRequest::parse_line(text) {
        Ok(request) => request,
        Err(e) => return malformed(e),
    };
    Some(ask_main_thread(request, shared, tx))
}

/// Hands a request to the main thread and waits (bounded) for its answer.
fn ask_main_thread(request: OperatorRequest, shared: &Shared, tx: &SyncSender<PendingRequest>) -> String {
    let (reply_tx, reply_rx) = mpsc::sync_channel(1);
    let stage = Arc::new(AtomicU8::new(WAITING));
    match tx.try_send(PendingRequest::new(request, reply_tx, Arc::clone(&stage))) {
        Ok(()) => {}
        Err(TrySendError::Full(_)) => {
            return error_line("the daemon is busy (its request queue is full); nothing was done, retry in a moment");
        }
        Err(TrySendError::Disconnected(_)) => {
            return error_line("the daemon's main loop has ended (it is shutting down); nothing was done");
        }
    }
    shared.counters.requests.fetch_add(1, Ordering::Relaxed);
    let timeout = shared.options.answer_timeout;
    let ms = timeout.as_millis();
    match reply_rx.recv_timeout(timeout) {
        Ok(reply) => return reply.to_line(),
        Err(RecvTimeoutError::Disconnected) => return dropped(),
        Err(RecvTimeoutError::Timeout) => {}
    }
    // Late: abandon the request unless the main thread has already claimed it (then it is acting: wait for it).
    if stage.compare_exchange(WAITING, ABANDONED, Ordering::AcqRel, Ordering::Acquire).is_ok() {
        shared.counters.timeouts.fetch_add(1, Ordering::Relaxed);
        return error_line(&format!(
            "the daemon did not answer within {ms} ms; the request was dropped, nothing was done: retry, and see \
             the daemon's log if this repeats"
        ));
    }
    match reply_rx.recv_timeout(timeout) {
        Ok(reply) => reply.to_line(),
        Err(RecvTimeoutError::Disconnected) => dropped(),
        Err(RecvTimeoutError::Timeout) => {
            shared.counters.timeouts.fetch_add(1, Ordering::Relaxed);
            error_line(&format!(
                "the daemon took the request but did not answer within {} ms; check `hvla ctl status` to see \
                 whether it was done",
                2 * ms
            ))
        }
    }
}

fn dropped() -> String {
    error_line("the daemon dropped the request without answering (a bug; see its log); check `hvla ctl status`")
}
