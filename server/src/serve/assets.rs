//! The browser UI, built from `web/` by `build.rs` (Vite) and embedded in the binary, so that
//! `cargo run --release` alone serves a working page.

include!(concat!(env!("OUT_DIR"), "/web_assets.rs"));

/// The content type and bytes of an embedded file (`/index.html`, `/assets/...`).
pub fn find(path: &str) -> Option<(&'static str, &'static [u8])> {
    WEB_FILES.iter().find(|(p, _)| *p == path).map(|(p, bytes)| (content_type(p), *bytes))
}

fn content_type(path: &str) -> &'static str {
    match path.rsplit('.').next() {
        Some("html") => "text/html; charset=utf-8",
        Some("js") => "text/javascript; charset=utf-8",
        Some("css") => "text/css; charset=utf-8",
        Some("svg") => "image/svg+xml",
        Some("png") => "image/png",
        Some("json") => "application/json",
        Some("woff2") => "font/woff2",
        _ => "application/octet-stream",
    }
}
