//! Connections per client address (`--max-connections-per-ip`), so that one host cannot take
//! every one of the `--max-connections` slots.
//!
//! The total limit can leave new connections waiting in the kernel's listen backlog, since it
//! needs no knowledge of who is waiting. This one cannot: a connection's address is known only
//! once it is accepted. So a connection over its address's limit is accepted and closed at once
//! with a reset (its client sees UNAVAILABLE, "connection reset", and may retry later), and it
//! never holds one of the total's slots.
//!
//! An address is the peer's IP (an IPv4-mapped IPv6 address counts as its IPv4 address), so
//! every client behind one proxy, load balancer or NAT shares one count: there, raise the limit
//! or turn it off (0).

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::{Arc, Mutex};

/// Open connections per address, shared by the accept loop and the connections' guards.
///
/// A std `Mutex`: it is held only to add or take one from a count, never across an await, and
/// the accept loop and the connections' drops are the only users.
#[derive(Debug, Default)]
pub struct AddressCounts {
    /// Connections each address may have open at once (`None`: no limit).
    limit: Option<usize>,
    open: Mutex<HashMap<IpAddr, usize>>,
}

impl AddressCounts {
    /// Counts limited to `limit` connections per address (`None`: counted, never refused).
    pub fn new(limit: Option<usize>) -> Arc<Self> {
        Arc::new(Self {
            limit,
            open: Mutex::default(),
        })
    }

    /// A slot of `addr`, held by its connection until dropped; `None` when `addr` has
    /// `limit` connections open already.
    pub fn admit(self: &Arc<Self>, addr: IpAddr) -> Option<AddressSlot> {
        let addr = addr.to_canonical();
        let mut open = self
            .open
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let n = open.entry(addr).or_insert(0);
        if self.limit.is_some_and(|limit| *n >= limit) {
            return None;
        }
        *n += 1;
        Some(AddressSlot {
            counts: Arc::clone(self),
            addr,
        })
    }

    /// Connections `addr` has open.
    pub fn open(&self, addr: IpAddr) -> usize {
        let open = self
            .open
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        open.get(&addr.to_canonical()).copied().unwrap_or(0)
    }

    /// The limit per address.
    pub fn limit(&self) -> Option<usize> {
        self.limit
    }
}

/// One open connection of an address; gives its count back when dropped.
#[derive(Debug)]
pub struct AddressSlot {
    counts: Arc<AddressCounts>,
    addr: IpAddr,
}

impl Drop for AddressSlot {
    fn drop(&mut self) {
        let mut open = self
            .counts
            .open
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(n) = open.get_mut(&self.addr) {
            *n = n.saturating_sub(1);
            // No entry outlives its last connection: the map holds only addresses with one open.
            if *n == 0 {
                open.remove(&self.addr);
            }
        }
    }
}

/// The default `--max-connections-per-ip` for `max_connections` in all: a quarter, at least 1.
pub fn default_limit(max_connections: usize) -> usize {
    (max_connections / 4).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_address_over_its_limit_is_refused_and_others_are_not() {
        let counts = AddressCounts::new(Some(2));
        let a: IpAddr = "127.0.0.1".parse().expect("ip");
        let b: IpAddr = "127.0.0.2".parse().expect("ip");
        let first = counts.admit(a).expect("first");
        let second = counts.admit(a).expect("second");
        assert!(counts.admit(a).is_none(), "a third from the same address");
        let other = counts.admit(b).expect("another address");
        assert_eq!((counts.open(a), counts.open(b)), (2, 1));
        drop(first);
        let third = counts.admit(a).expect("a slot freed");
        // An IPv4-mapped IPv6 peer is the same address.
        let mapped: IpAddr = "::ffff:127.0.0.1".parse().expect("ip");
        assert!(counts.admit(mapped).is_none());
        drop((second, third, other));
        assert_eq!((counts.open(a), counts.open(b)), (0, 0));
        assert!(counts.open.lock().expect("lock").is_empty(), "entries left");
    }

    #[test]
    fn no_limit_counts_without_refusing() {
        let counts = AddressCounts::new(None);
        let a: IpAddr = "10.0.0.1".parse().expect("ip");
        let slots: Vec<_> = (0..100)
            .map(|_| counts.admit(a).expect("admitted"))
            .collect();
        assert_eq!(counts.open(a), 100);
        drop(slots);
        assert_eq!(counts.open(a), 0);
    }

    #[test]
    fn the_default_is_a_quarter_and_at_least_one() {
        assert_eq!(default_limit(1024), 256);
        assert_eq!(default_limit(3), 1);
        assert_eq!(default_limit(1), 1);
    }
}
