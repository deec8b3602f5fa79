//! `hvla calibrate annotate IMAGES_DIR --listen 127.0.0.1:PORT`: the click helper. A one-page web server on loopback (std::net, HTTP/1.1, one request per connection) that shows each PNG and appends every click as a correspondences line.
//!
//! Why a browser page and not a GUI: it needs no toolkit in the build, works over an SSH tunnel from the robot
//! computer, and is tested with plain HTTP requests. Loopback only: anyone who can reach it can write the file.
//!
//! Routes: `GET /` the page; `GET /image/NAME` a PNG of IMAGES_DIR (only names listed there, so no path
//! leaves the folder); `POST /click` with `{"image": NAME, "arm": "left"|"right", "u_px": U, "v_px": V}`
//! appends one line to the output file and answers it. When `NAME.json` (the image's name plus `.json`) holds
//! `{"q_rad": {"left": [6], "right": [6]}}`, the line carries the clicked arm's joint angles.

use std::io::{self, BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use serde::Deserialize;

/// `hvla calibrate annotate`.
#[derive(Debug, Args)]
pub struct AnnotateArgs {
    /// The folder of PNG images (and their NAME.png.json joint angles).
    pub images_dir: PathBuf,
    /// Where to serve, loopback only.
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8765")]
    pub listen: String,
    /// The correspondences file clicks are appended to. Default: IMAGES_DIR/correspondences.jsonl.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// Longest request head and body accepted, bytes (a click is ~100 bytes).
const MAX_HEAD_BYTES: usize = 16 * 1024;
const MAX_BODY_BYTES: usize = 4 * 1024;
/// A client that sends nothing for this long is dropped, so one stuck connection cannot block the helper.
const IO_TIMEOUT: Duration = Duration::from_secs(5);

/// What the server serves and writes.
#[derive(Debug, Clone)]
pub struct Session {
    images_dir: PathBuf,
    out_path: PathBuf,
}

impl Session {
    /// A session over `images_dir` writing to `out_path` (default `images_dir/correspondences.jsonl`).
    pub fn new(images_dir: &Path, out_path: Option<&Path>) -> Result<Session, String> {
        if !images_dir.is_dir() {
            return Err(format!("{} is not a folder: give the folder of PNG images to annotate", images_dir.display()));
        }
        let out_path = out_path.map_or_else(|| images_dir.join("correspondences.jsonl"), Path::to_path_buf);
        Ok(Session { images_dir: images_dir.to_path_buf(), out_path })
    }

    /// The correspondences file.
    pub fn out_path(&self) -> &Path {
        &self.out_path
    }

    /// The PNG file names in the folder, sorted.
    pub fn images(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.images_dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| e.file_name().into_string().ok())
            .filter(|n| n.to_ascii_lowercase().ends_with(".png"))
            .collect();
        names.sort();
        names
    }

    /// The joint angles of `arm` beside `image`, if given.
    fn joint_angles(&self, image: &str, arm: &str) -> Result<Option<[f64; 6]>, String> {
        #[derive(Deserialize)]
        struct Sidecar {
            q_rad: std::collections::BTreeMap<String, [f64; 6]>,
        }
        let path = self.images_dir.join(format!("{image}.json"));
        let Ok(text) = std::fs::read_to_string(&path) else { return Ok(None) };
        let sidecar: Sidecar = serde_json::from_str(&text).map_err(|e| {
            format!("{}: {e} (expected {{\"q_rad\": {{\"left\": [6 angles], \"right\": [6 angles]}}}})", path.display())
        })?;
        Ok(sidecar.q_rad.get(arm).copied())
    }
}

/// Binds `--listen` (loopback only), prints `listening on http://ADDR/` and serves until the process ends.
pub fn run(args: &AnnotateArgs) -> Result<(), String> {
    let session = Session::new(&args.images_dir, args.out.as_deref())?;
    let addrs: Vec<SocketAddr> =
        args.listen.to_socket_addrs().map_err(|e| format!("--listen {}: {e}", args.listen))?.collect();
    if addrs.is_empty() || addrs.iter().any(|a| !a.ip().is_loopback()) {
        return Err(format!(
            "--listen {} is not a loopback address: the helper writes files for whoever reaches it; use \
             127.0.0.1:PORT (and an SSH tunnel from another machine)",
            args.listen
        ));
    }
    let listener = TcpListener::bind(&addrs[..]).map_err(|e| format!("cannot listen on {}: {e}", args.listen))?;
    let addr = listener.local_addr().map_err(|e| e.to_string())?;
    println!("listening on http://{addr}/");
    let _ = io::stdout().flush();
    eprintln!(
        "{} image(s) in {}; clicks go to {}",
        session.images().len(),
        args.images_dir.display(),
        session.out_path.display()
    );
    serve(&listener, &session).map_err(|e| format!("serving stopped: {e}"))
}

/// Answers connections one at a time, for ever (a failed connection is reported and the next one served).
pub fn serve(listener: &TcpListener, session: &Session) -> io::Result<()> {
    for stream in listener.incoming() {
        match stream {
            Ok(s) => {
                if let Err(e) = handle(s, session) {
                    eprintln!("hvla calibrate annotate: a request failed: {e}");
                }
            }
            Err(e) => eprintln!("hvla calibrate annotate: accept failed: {e}"),
        }
    }
    Ok(())
}

/// A response: status, content type, body.
struct Response {
    status: u16,
    content_type: &'static str,
    body: Vec<u8>,
}

impl Response {
    fn text(status: u16, text: impl Into<String>) -> Response {
        Response { status, content_type: "text/plain; charset=utf-8", body: text.into().into_bytes() }
    }
}

fn handle(stream: TcpStream, session: &Session) -> io::Result<()> {
    stream.set_read_timeout(Some(IO_TIMEOUT))?;
    stream.set_write_timeout(Some(IO_TIMEOUT))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let response = match read_request(&mut reader) {
        Ok((method, path, body)) => route(&method, &path, &body, session),
        Err(e) => Response::text(400, e),
    };
    let reason = match response.status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        _ => "Internal Server Error",
    };
    let mut out = stream;
    write!(
        out,
        "HTTP/1.1 {} {reason}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: \
         close\r\n\r\n",
        response.status,
        response.content_type,
        response.body.len()
    )?;
    out.write_all(&response.body)?;
    out.flush()
}

/// Method, path and body of one request (heads and bodies bounded).
fn read_request(reader: &mut impl BufRead) -> Result<(String, String, Vec<u8>), String> {
    let mut head = Vec::new();
    let mut line = Vec::new();
    let mut content_length = 0usize;
    let mut request_line = String::new();
    loop {
        line.clear();
        let n =
            (&mut *reader).take((MAX_HEAD_BYTES - head.len().min(MAX_HEAD_BYTES)) as u64).read_until(b'\n', &mut line);
        let n = n.map_err(|e| format!("reading the request: {e}"))?;
        if n == 0 || !line.ends_with(b"\n") {
            return Err("the request head is incomplete or longer than 16 KiB".to_string());
        }
        head.extend_from_slice(&line);
        let text = String::from_utf8_lossy(&line).trim_end().to_string();
        if request_line.is_empty() {
            request_line = text;
            continue;
        }
        if text.is_empty() {
            break;
        }
        if let Some((name, value)) = text.split_once(':')
            && name.trim().eq_ignore_ascii_case("content-length")
        {
            content_length = value.trim().parse().map_err(|_| format!("bad Content-Length {value:?}"))?;
        }
    }
    if content_length > MAX_BODY_BYTES {
        return Err(format!("a body of {content_length} bytes; at most {MAX_BODY_BYTES}"));
    }
    let mut body = vec![0; content_length];
    reader.read_exact(&mut body).map_err(|e| format!("reading the body: {e}"))?;
    let mut parts = request_line.split_whitespace();
    match (parts.next(), parts.next()) {
        (Some(method), Some(path)) => Ok((method.to_string(), path.to_string(), body)),
        _ => Err(format!("not an HTTP request line: {request_line:?}")),
    }
}

/// `%XX` decoding of a path segment.
fn percent_decode(s: &str) -> Option<String> {
    let bytes = s.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

fn route(method: &str, path: &str, body: &[u8], session: &Session) -> Response {
    match (method, path) {
        ("GET", "/") => {
            Response { status: 200, content_type: "text/html; charset=utf-8", body: page(session).into_bytes() }
        }
        ("GET", p) if p.starts_with("/image/") => {
            let name = percent_decode(&p["/image/".len()..]);
            match name.filter(|n| session.images().contains(n)) {
                Some(n) => match std::fs::read(session.images_dir.join(&n)) {
                    Ok(bytes) => Response { status: 200, content_type: "image/png", body: bytes },
                    Err(e) => Response::text(500, format!("cannot read {n}: {e}")),
                },
                None => Response::text(404, "no such image in the folder"),
            }
        }
        ("POST", "/click") => match click(body, session) {
            Ok(line) => Response::text(200, line),
            Err(e) => Response::text(400, e),
        },
        (_, "/" | "/click") => Response::text(405, "GET / or POST /click"),
        _ => Response::text(404, "not found: GET /, GET /image/NAME, POST /click"),
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Click {
    image: String,
    arm: String,
    u_px: f64,
    v_px: f64,
}

/// Validates a click and appends its line; returns the line.
fn click(body: &[u8], session: &Session) -> Result<String, String> {
    let c: Click = serde_json::from_slice(body).map_err(|e| {
        format!("{e}: expected {{\"image\": NAME, \"arm\": \"left\"|\"right\", \"u_px\": U, \"v_px\": V}}")
    })?;
    if c.arm != "left" && c.arm != "right" {
        return Err(format!("arm {:?} is not \"left\" or \"right\"", c.arm));
    }
    if !session.images().contains(&c.image) {
        return Err(format!("no image {:?} in the folder", c.image));
    }
    if !(c.u_px.is_finite() && c.v_px.is_finite()) {
        return Err("u_px and v_px must be numbers".to_string());
    }
    let mut line = serde_json::json!({ "arm": c.arm, "u_px": c.u_px, "v_px": c.v_px });
    if let Some(q) = session.joint_angles(&c.image, &c.arm)? {
        line["q_rad"] = serde_json::json!(q);
    }
    line["image"] = serde_json::json!(c.image);
    let text = line.to_string();
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&session.out_path)
        .map_err(|e| format!("cannot open {}: {e}", session.out_path.display()))?;
    writeln!(file, "{text}").map_err(|e| format!("cannot write {}: {e}", session.out_path.display()))?;
    Ok(text)
}

/// HTML-escapes text for the page.
fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn page(session: &Session) -> String {
    let mut figures = String::new();
    for name in session.images() {
        let has_q = session.images_dir.join(format!("{name}.json")).is_file();
        let url: String = name
            .bytes()
            .map(|b| {
                if b.is_ascii_alphanumeric() || b"-_.".contains(&b) {
                    (b as char).to_string()
                } else {
                    format!("%{b:02X}")
                }
            })
            .collect();
        figures.push_str(&format!(
            "<figure><figcaption>{} — joint angles: {}</figcaption><div class=\"wrap\"><img src=\"/image/{url}\" \
             data-name=\"{}\" onclick=\"clicked(event, this)\"></div></figure>\n",
            escape(&name),
            if has_q { "yes" } else { "none (add NAME.png.json)" },
            escape(&name)
        ));
    }
    format!(
        r#"<!doctype html>
<html><head><meta charset="utf-8"><title>hvla calibrate annotate</title>
<style>
body {{ font-family: sans-serif; margin: 1em; }}
.wrap {{ position: relative; display: inline-block; }}
img {{ image-rendering: pixelated; cursor: crosshair; }}
.dot {{ position: absolute; width: 7px; height: 7px; margin: -4px 0 0 -4px; border-radius: 50%; pointer-events: none; }}
.left {{ background: #f0f; }} .right {{ background: #0ff; }}
#controls {{ position: sticky; top: 0; background: #fff; padding: .5em 0; }}
</style></head><body>
<div id="controls">Arm: <label><input type="radio" name="arm" value="left" checked> left</label>
<label><input type="radio" name="arm" value="right"> right</label>
— click the marker's centre; each click appends a line to <code>{out}</code>. <span id="log"></span></div>
{figures}
<script>
function clicked(ev, img) {{
  const arm = document.querySelector('input[name=arm]:checked').value;
  // The image may be scaled; pixel (u, v) has its centre at integer (u, v), so its left edge is at u - 0.5.
  const u = ev.offsetX * img.naturalWidth / img.clientWidth - 0.5;
  const v = ev.offsetY * img.naturalHeight / img.clientHeight - 0.5;
  fetch('/click', {{ method: 'POST', headers: {{ 'Content-Type': 'application/json' }},
    body: JSON.stringify({{ image: img.dataset.name, arm: arm, u_px: u, v_px: v }}) }})
    .then(r => r.text().then(t => {{
      document.getElementById('log').textContent = (r.ok ? 'recorded ' : 'refused: ') + t;
      if (r.ok) {{
        const d = document.createElement('div');
        d.className = 'dot ' + arm; d.style.left = ev.offsetX + 'px'; d.style.top = ev.offsetY + 'px';
        img.parentNode.appendChild(d);
      }}
    }}));
}}
</script></body></html>
"#,
        out = escape(&session.out_path.display().to_string()),
    )
}
