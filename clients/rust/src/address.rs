//! Server addresses: a `dns:///name:port` target resolved into the servers
//! behind it ([`resolve`]), and the name their TLS certificates carry
//! ([`dns_name`]).

use crate::error::{ClientError, Result};

/// The host of a `dns:///host:port` target, if `target` is one.
#[must_use]
pub fn dns_name(target: &str) -> Option<&str> {
    let rest = target.strip_prefix("dns:///")?;
    Some(match rest.rsplit_once(':') {
        Some((host, _)) => host.trim_start_matches('[').trim_end_matches(']'),
        None => rest,
    })
}

/// The server addresses a target names: `dns:///name:port` resolves `name`
/// (every A/AAAA record, e.g. every pod behind a Kubernetes headless
/// Service) into `ip:port` addresses, sorted and without duplicates so that
/// every client of one name sees the same order; anything else is one
/// address, returned as it is.
///
/// # Errors
/// [`ClientError::InvalidAddress`] for a `dns:` target with an authority
/// (`dns://server/...`, not supported), without a port, or that resolves to
/// nothing.
pub async fn resolve(target: &str) -> Result<Vec<String>> {
    let invalid = |reason: &str| ClientError::InvalidAddress {
        addr: target.to_owned(),
        reason: reason.to_owned(),
    };
    let Some(rest) = target.strip_prefix("dns:") else {
        return Ok(vec![target.to_owned()]);
    };
    let Some(host_port) = rest.strip_prefix("///") else {
        return Err(invalid(
            "expected dns:///name:port (a DNS server authority is not supported)",
        ));
    };
    if !host_port.rsplit_once(':').is_some_and(|(h, p)| {
        !h.is_empty() && !p.is_empty() && p.bytes().all(|b| b.is_ascii_digit())
    }) {
        return Err(invalid("expected dns:///name:port with a numeric port"));
    }
    let mut addrs: Vec<std::net::SocketAddr> = tokio::net::lookup_host(host_port)
        .await
        .map_err(|e| invalid(&format!("cannot resolve: {e}")))?
        .collect();
    addrs.sort();
    addrs.dedup();
    if addrs.is_empty() {
        return Err(invalid("resolves to no address"));
    }
    Ok(addrs.iter().map(ToString::to_string).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dns_names() {
        assert_eq!(
            dns_name("dns:///uav-env.ns.svc:50051"),
            Some("uav-env.ns.svc")
        );
        assert_eq!(dns_name("dns:///[::1]:50051"), Some("::1"));
        assert_eq!(dns_name("127.0.0.1:50051"), None);
    }

    #[tokio::test]
    async fn resolves_targets() -> Result<()> {
        assert_eq!(resolve("10.0.0.1:50051").await?, vec!["10.0.0.1:50051"]);
        assert_eq!(
            resolve("dns:///127.0.0.1:50051").await?,
            vec!["127.0.0.1:50051"]
        );
        let local = resolve("dns:///localhost:7").await?;
        assert!(local.iter().all(|a| a.ends_with(":7")), "{local:?}");
        for bad in [
            "dns://resolver.invalid/x:1",
            "dns:///x",
            "dns:///x:port",
            "dns:///:1",
        ] {
            assert!(
                matches!(resolve(bad).await, Err(ClientError::InvalidAddress { .. })),
                "{bad}"
            );
        }
        Ok(())
    }
}
