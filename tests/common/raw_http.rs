//! HTTP/1.1 over a raw socket, for what reqwest cannot do: hold a request in
//! flight at the server for as long as a test needs (shared by tests/api and
//! tests/storage, included with `#[path]`). Blocking: call it from
//! `spawn_blocking`.

use std::io::{Read, Write};
use std::net::TcpStream;

/// A request whose head was sent with `Expect: 100-continue` and answered
/// `100 Continue`, its body withheld: the server answers that once the
/// handler reads the body, so from then on the request is in flight at the
/// server, and it cannot complete before [`HeldRequest::finish`].
pub struct HeldRequest {
    stream: TcpStream,
    body: Vec<u8>,
}

impl HeldRequest {
    /// Send the head of `method path` with a JSON `body` to `addr`
    /// (`host:port`) and wait for the server's `100 Continue`.
    pub fn open(addr: &str, method: &str, path: &str, body: Vec<u8>) -> Self {
        let mut stream = TcpStream::connect(addr).unwrap();
        write!(
            stream,
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nExpect: 100-continue\r\nConnection: close\r\n\r\n",
            body.len()
        )
        .unwrap();
        let mut interim = Vec::new();
        let mut byte = [0u8; 1];
        while !interim.ends_with(b"\r\n\r\n") {
            stream.read_exact(&mut byte).unwrap();
            interim.push(byte[0]);
        }
        let interim = String::from_utf8_lossy(&interim).into_owned();
        assert!(interim.starts_with("HTTP/1.1 100 "), "{interim}");
        Self { stream, body }
    }

    /// Send the body (once; a server that is gone is not an error).
    pub fn send_body(&mut self) {
        let body = std::mem::take(&mut self.body);
        let _ = self.stream.write_all(&body);
    }

    /// Send the body and read the response to its end: status, head and
    /// body; status 0 when the server is gone and nothing came back.
    pub fn finish(mut self) -> (u16, String, String) {
        self.send_body();
        let mut response = Vec::new();
        let _ = self.stream.read_to_end(&mut response);
        split_response(&response)
    }
}

/// A raw HTTP/1.1 response split into its status (0 when there is none),
/// its head and its body (not de-chunked: the tests read sized bodies).
pub fn split_response(raw: &[u8]) -> (u16, String, String) {
    let text = String::from_utf8_lossy(raw).into_owned();
    let (head, rest) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    (status, head.to_owned(), rest.to_owned())
}
