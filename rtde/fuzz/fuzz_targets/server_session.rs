//! Any bytes sent to a live server on loopback: the server must not panic
//! (it closes the connection on malformed input) and must keep serving a
//! second client.
#![no_main]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::{Arc, OnceLock};
use std::time::Duration;

use libfuzzer_sys::fuzz_target;
use s2s_rtde::server::{Server, ServerConfig, WallClock};

fn server() -> &'static Server {
    static S: OnceLock<Server> = OnceLock::new();
    S.get_or_init(|| {
        let cfg = ServerConfig {
            bind: "127.0.0.1:0".parse().unwrap(),
            ..Default::default()
        };
        Server::bind(cfg, Arc::new(WallClock::default())).unwrap()
    })
}

fuzz_target!(|data: &[u8]| {
    let s = server();
    let mut t = TcpStream::connect(s.local_addr()).unwrap();
    let _ = t.write_all(data);
    let _ = t.shutdown(std::net::Shutdown::Write);
    t.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let mut b = [0u8; 4096];
    while matches!(t.read(&mut b), Ok(n) if n > 0) {}
    // the server still answers a fresh client
    let mut c = TcpStream::connect(s.local_addr()).unwrap();
    c.write_all(&[0, 5, b'V', 0, 2]).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut r = [0u8; 4];
    c.read_exact(&mut r).unwrap();
    assert_eq!(r, [0, 4, b'V', 1]);
});
