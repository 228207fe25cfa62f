//! What of a client's input and credentials may leave the server: status messages echo at most
//! a bounded prefix of any client string, and logs show session ids only redacted.

/// Characters of one client string (a quoted span of a message) kept.
pub const MAX_ECHO_CHARS: usize = 64;

/// Characters of a whole status message, at most (a backstop: messages are short anyway).
pub const MAX_MESSAGE_CHARS: usize = 1024;

/// Hex digits of a session id shown in logs and in ListSessions.
pub const SESSION_ID_PREFIX: usize = 8;

/// A session id as logs may show it: its first [`SESSION_ID_PREFIX`] characters and `…`. The
/// full id is the session's only credential.
pub fn session_id(id: &str) -> String {
    format!("{}…", prefix(id, SESSION_ID_PREFIX))
}

/// `s`, cut to its first `max` characters with `…` appended when longer.
pub fn clip(s: &str, max: usize) -> String {
    let p = prefix(s, max);
    if p.len() == s.len() {
        s.to_string()
    } else {
        format!("{p}…")
    }
}

/// `message` as a status may carry it: every span quoted with backticks or double quotes (how
/// the server and serde quote client strings: session ids, preset names, unknown keys and
/// variants, string values) is cut to [`MAX_ECHO_CHARS`], and the whole to
/// [`MAX_MESSAGE_CHARS`].
pub fn bounded(message: &str) -> String {
    let mut out = String::with_capacity(message.len().min(MAX_MESSAGE_CHARS + 8));
    let mut rest = message;
    while let Some(open) = rest.find(['`', '"']) {
        let quote = &rest[open..=open];
        out.push_str(&rest[..=open]);
        let after = &rest[open + 1..];
        let Some(close) = after.find(quote) else {
            // An unclosed quote: the rest is one client string.
            out.push_str(&clip(after, MAX_ECHO_CHARS));
            rest = "";
            break;
        };
        out.push_str(&clip(&after[..close], MAX_ECHO_CHARS));
        out.push_str(quote);
        rest = &after[close + 1..];
        if out.len() > 4 * MAX_MESSAGE_CHARS {
            break;
        }
    }
    out.push_str(rest);
    clip(&out, MAX_MESSAGE_CHARS)
}

/// The first `max` characters of `s` (on a character boundary).
fn prefix(s: &str, max: usize) -> &str {
    match s.char_indices().nth(max) {
        Some((i, _)) => &s[..i],
        None => s,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quoted_client_strings_are_clipped_and_the_rest_kept() {
        let key = "k".repeat(1 << 20);
        let m = bounded(&format!(
            "config_json: unknown field `{key}`, expected one of `uav`, `lidar`"
        ));
        assert!(m.starts_with("config_json: unknown field `kkkk"), "{m}");
        assert!(m.ends_with("…`, expected one of `uav`, `lidar`"), "{m}");
        assert!(m.chars().count() < 200, "{}", m.len());
        let value = bounded(&format!("invalid type: string \"{key}\", expected f64"));
        assert!(value.ends_with("…\", expected f64"), "{value}");
        assert_eq!(bounded("plain `short` text"), "plain `short` text");
    }

    #[test]
    fn unclosed_quotes_and_long_messages_are_bounded() {
        let m = bounded(&format!("session `{}", "é".repeat(5000)));
        assert_eq!(m.chars().count(), "session `".len() + MAX_ECHO_CHARS + 1);
        let long = bounded(&"x".repeat(10_000));
        assert_eq!(long.chars().count(), MAX_MESSAGE_CHARS + 1);
    }

    #[test]
    fn session_ids_keep_a_prefix() {
        assert_eq!(session_id("0123456789abcdef0123456789abcdef"), "01234567…");
        assert_eq!(session_id("ab"), "ab…");
    }
}
