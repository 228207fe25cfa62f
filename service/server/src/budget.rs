//! The server-wide memory budget (`--memory-budget`): every session, and every shared-memory
//! file, is charged its estimated bytes *before* it is allocated, so a server that would not
//! fit a session refuses it with RESOURCE_EXHAUSTED instead of aborting when an allocation
//! fails (or being OOM-killed) later.
//!
//! A [`Charge`] is the RAII receipt of an admitted amount: it sits beside what it pays for (the
//! session's state, its shared-memory file) and gives the bytes back when dropped, so a closed,
//! reaped or failed session cannot keep its charge.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::ServiceError;

/// Share of the memory limit a default budget admits: the rest is headroom for what the
/// estimates do not count (in-flight messages, connection buffers, allocator fragmentation).
pub const DEFAULT_FRACTION: f64 = 0.75;
/// Taken off a default budget for the server itself (runtime, thread stacks, code).
pub const DEFAULT_RESERVE: u64 = 64 << 20;

/// A server's memory budget and what is charged against it.
#[derive(Debug)]
pub struct MemoryBudget {
    /// Bytes admitted at most; 0 admits everything (no limit).
    total: u64,
    used: AtomicU64,
}

impl MemoryBudget {
    /// A budget of `total` bytes; 0 means no limit (charges are still counted).
    pub fn new(total: u64) -> Arc<Self> {
        Arc::new(Self {
            total,
            used: AtomicU64::new(0),
        })
    }

    /// The budget in bytes (0: no limit).
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Bytes charged now.
    pub fn used(&self) -> u64 {
        self.used.load(Ordering::Relaxed)
    }

    /// Charges `bytes` for `what` (e.g. "this session"), or refuses with RESOURCE_EXHAUSTED if
    /// they do not fit in what is left. Atomic: two charges that only fit one at a time never
    /// both pass.
    pub fn charge(self: &Arc<Self>, bytes: u64, what: &str) -> Result<Charge, ServiceError> {
        let total = self.total;
        let admitted = self
            .used
            .fetch_update(Ordering::AcqRel, Ordering::Acquire, |used| {
                used.checked_add(bytes)
                    .filter(|after| total == 0 || *after <= total)
            });
        match admitted {
            Ok(_) => Ok(Charge {
                budget: Arc::clone(self),
                bytes,
            }),
            Err(used) => Err(ServiceError::ResourceExhausted(format!(
                "{what} needs about {} MiB; the server's memory budget (--memory-budget) has {} MiB \
                 of {} MiB left; close a session, ask for fewer arenas, or run the server with a \
                 larger --memory-budget",
                mib(bytes),
                total.saturating_sub(used) >> 20,
                total >> 20,
            ))),
        }
    }
}

/// MiB rounded up, so that a small charge never reads "0 MiB".
fn mib(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20)
}

/// Bytes admitted against a [`MemoryBudget`]; dropping it gives them back.
#[derive(Debug)]
pub struct Charge {
    budget: Arc<MemoryBudget>,
    bytes: u64,
}

impl Charge {
    /// The bytes it holds.
    pub fn bytes(&self) -> u64 {
        self.bytes
    }

    /// The budget it is charged against.
    pub fn budget(&self) -> &Arc<MemoryBudget> {
        &self.budget
    }
}

impl Drop for Charge {
    fn drop(&mut self) {
        self.budget.used.fetch_sub(self.bytes, Ordering::AcqRel);
    }
}

/// Parses a byte count: a plain number of bytes, or a number with a unit: `K`/`KiB`, `M`/`MiB`,
/// `G`/`GiB`, `T`/`TiB` (powers of 1024), `KB`, `MB`, `GB`, `TB` (powers of 1000), `B`; case
/// and a space before the unit do not matter, and fractions are allowed (`1.5GiB`).
pub fn parse_bytes(text: &str) -> Result<u64, String> {
    let t = text.trim();
    let split = t
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(t.len());
    let (number, unit) = t.split_at(split);
    let scale: u64 = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kib" => 1 << 10,
        "m" | "mib" => 1 << 20,
        "g" | "gib" => 1 << 30,
        "t" | "tib" => 1 << 40,
        "kb" => 1_000,
        "mb" => 1_000_000,
        "gb" => 1_000_000_000,
        "tb" => 1_000_000_000_000,
        other => {
            return Err(format!(
                "unknown unit `{other}` in `{text}`: use bytes, or KiB, MiB, GiB, TiB (or KB, MB, GB, TB)"
            ));
        }
    };
    let value: f64 = number
        .parse()
        .map_err(|_| format!("`{text}` is not a byte count such as 2GiB, 512MiB or 1000000"))?;
    let bytes = value * scale as f64;
    if !(bytes.is_finite() && (0.0..=u64::MAX as f64).contains(&bytes)) {
        return Err(format!("`{text}` is out of range"));
    }
    Ok(bytes.round() as u64)
}

/// The default budget: [`DEFAULT_FRACTION`] of the memory this process may use, less
/// [`DEFAULT_RESERVE`] (at least half of the limit). The limit is the tightest of the cgroup
/// limits on the way from this process's cgroup to the root (v2 `memory.max`, v1
/// `memory.limit_in_bytes`), the machine's `MemTotal`, and the room the address-space limits
/// leave ([`address_space_room`]: RLIMIT_AS and RLIMIT_DATA, `ulimit -v` and `ulimit -d`); 0
/// (no limit) where none can be read.
pub fn default_memory_budget() -> u64 {
    combined_budget(memory_limit(), address_space_room())
}

/// The default budget of a memory limit and an address-space room, each optional: the smaller
/// of the two budgets; never 0 (which would mean no limit) where a limit exists, however small.
pub fn combined_budget(memory_limit: Option<u64>, address_space_room: Option<u64>) -> u64 {
    [memory_limit, address_space_room]
        .into_iter()
        .flatten()
        .map(|limit| budget_of_limit(limit).max(1))
        .min()
        .unwrap_or(0)
}

/// Address space a thread the server has yet to start may take: its stack (2 MiB, Rust's
/// default) and the 64 MiB heap glibc reserves for its malloc arena. Reserved, not used, but
/// RLIMIT_AS counts reservations.
pub const THREAD_ADDRESS_SPACE: u64 = 66 << 20;

/// Threads the server may start after the budget is set, beyond one per core (the step pool):
/// tokio's blocking threads, the stdin watcher, the metrics server.
pub const LATER_THREADS: u64 = 8;

/// Room for sessions under the soft address-space limits, if any is set: RLIMIT_AS less what
/// the process maps now (`VmSize`) and the address space of the threads it has yet to start
/// ([`THREAD_ADDRESS_SPACE`] each: one per core and [`LATER_THREADS`]), and RLIMIT_DATA less
/// its data now (`VmData`; reservations without write access do not count there), the smaller.
/// Without it, a server under `ulimit -v 3G` admitted sessions its allocations could not map
/// and aborted.
pub fn address_space_room() -> Option<u64> {
    use rustix::process::{Resource, getrlimit};
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get() as u64);
    let later_threads = (cores + LATER_THREADS) * THREAD_ADDRESS_SPACE;
    rlimit_room(
        getrlimit(Resource::As).current,
        status_bytes(&status, "VmSize:").saturating_add(later_threads),
        getrlimit(Resource::Data).current,
        status_bytes(&status, "VmData:"),
    )
}

/// The room of soft limits `address_space` and `data` (`None`: unlimited) above what is mapped
/// and what is data: the smaller; `None` when neither limit is set.
pub fn rlimit_room(
    address_space: Option<u64>,
    mapped: u64,
    data: Option<u64>,
    in_data: u64,
) -> Option<u64> {
    [
        address_space.map(|l| l.saturating_sub(mapped)),
        data.map(|l| l.saturating_sub(in_data)),
    ]
    .into_iter()
    .flatten()
    .min()
}

/// A `kB` line of `/proc/self/status` (e.g. `VmSize:`), in bytes; 0 when absent.
fn status_bytes(status: &str, key: &str) -> u64 {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .and_then(|rest| rest.split_whitespace().next())
        .and_then(|kib| kib.parse::<u64>().ok())
        .map_or(0, |kib| kib.saturating_mul(1024))
}

/// The budget a default derives from a memory limit.
pub fn budget_of_limit(limit: u64) -> u64 {
    let share = (limit as f64 * DEFAULT_FRACTION) as u64;
    share.saturating_sub(DEFAULT_RESERVE).max(limit / 2)
}

/// The memory this process may use: the tightest cgroup limit, or else `MemTotal`.
pub fn memory_limit() -> Option<u64> {
    let read = |p: &str| std::fs::read_to_string(p).ok();
    let mem_total = read("/proc/meminfo").and_then(|m| mem_total(&m));
    let cgroup = read("/proc/self/cgroup").unwrap_or_default();
    let mut limits: Vec<u64> = mem_total.into_iter().collect();
    for dir in cgroup_dirs(&cgroup, "/sys/fs/cgroup") {
        for file in ["memory.max", "memory.limit_in_bytes"] {
            if let Some(limit) = read(&format!("{dir}/{file}")).and_then(|s| cgroup_limit(&s)) {
                limits.push(limit);
            }
        }
    }
    limits.into_iter().min()
}

/// `MemTotal` of `/proc/meminfo`, in bytes.
fn mem_total(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// A cgroup limit file's value: `max` (v2) or a v1 "unlimited" near 2^63 is no limit.
fn cgroup_limit(text: &str) -> Option<u64> {
    let v: u64 = text.trim().parse().ok()?;
    (v < 1 << 60).then_some(v)
}

/// The memory-cgroup directories of `/proc/self/cgroup` under `root`, this process's first and
/// then every ancestor up to `root` itself (limits of ancestors bind too).
fn cgroup_dirs(proc_self_cgroup: &str, root: &str) -> Vec<String> {
    let mut dirs = Vec::new();
    for line in proc_self_cgroup.lines() {
        // `hierarchy-id:controllers:path`; v2 is `0::path`, v1 memory is `N:memory:path`.
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = match (parts.next(), parts.next(), parts.next()) {
            (Some(h), Some(c), Some(p)) => (h, c, p),
            _ => continue,
        };
        let base = if controllers.is_empty() {
            root.to_string()
        } else if controllers.split(',').any(|c| c == "memory") {
            format!("{root}/memory")
        } else {
            continue;
        };
        let mut path = path.trim_end_matches('/').to_string();
        loop {
            dirs.push(format!("{base}{path}"));
            match path.rfind('/') {
                Some(i) => path.truncate(i),
                None => break,
            }
        }
    }
    if dirs.is_empty() {
        dirs.push(root.to_string());
        dirs.push(format!("{root}/memory"));
    }
    dirs.dedup();
    dirs
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charges_are_refused_past_the_total_and_given_back_on_drop() {
        let b = MemoryBudget::new(100 << 20);
        let first = b.charge(60 << 20, "this session").expect("60 of 100 fits");
        let refused = b
            .charge(50 << 20, "this session")
            .expect_err("60 + 50 > 100");
        let msg = refused.to_string();
        assert!(
            msg.contains("--memory-budget") && msg.contains("needs about 50 MiB"),
            "{msg}"
        );
        assert!(msg.contains("has 40 MiB of 100 MiB left"), "{msg}");
        assert_eq!(refused.code(), tonic::Code::ResourceExhausted);
        assert_eq!(b.used(), 60 << 20);
        drop(first);
        assert_eq!(b.used(), 0);
        let again = b
            .charge(100 << 20, "this session")
            .expect("fits once freed");
        assert_eq!(again.bytes(), 100 << 20);
    }

    #[test]
    fn zero_is_no_limit_and_still_counts() {
        let b = MemoryBudget::new(0);
        let c = b.charge(u64::MAX / 2, "x").expect("no limit");
        assert_eq!(b.used(), u64::MAX / 2);
        assert!(
            b.charge(u64::MAX, "y").is_err(),
            "the count itself cannot overflow"
        );
        drop(c);
        assert_eq!(b.used(), 0);
    }

    #[test]
    fn concurrent_charges_never_overcommit() {
        // 8 threads race for a budget that fits 3 charges at a time, 1000 times each.
        let b = MemoryBudget::new(3 * 1000);
        let peak = Arc::new(AtomicU64::new(0));
        std::thread::scope(|s| {
            for _ in 0..8 {
                let (b, peak) = (Arc::clone(&b), Arc::clone(&peak));
                s.spawn(move || {
                    for _ in 0..1000 {
                        if let Ok(c) = b.charge(1000, "x") {
                            peak.fetch_max(b.used(), Ordering::Relaxed);
                            drop(c);
                        }
                    }
                });
            }
        });
        assert!(peak.load(Ordering::Relaxed) <= 3000);
        assert_eq!(b.used(), 0);
    }

    #[test]
    fn byte_counts_parse_with_units() {
        assert_eq!(parse_bytes("0"), Ok(0));
        assert_eq!(parse_bytes("1000000"), Ok(1_000_000));
        assert_eq!(parse_bytes("2GiB"), Ok(2 << 30));
        assert_eq!(parse_bytes("2 gib"), Ok(2 << 30));
        assert_eq!(parse_bytes("512MiB"), Ok(512 << 20));
        assert_eq!(parse_bytes("512M"), Ok(512 << 20));
        assert_eq!(parse_bytes("1.5GiB"), Ok(3 << 29));
        assert_eq!(parse_bytes("3GB"), Ok(3_000_000_000));
        for bad in ["", "GiB", "2 parsecs", "-1", "1e99TiB", "2..5G"] {
            assert!(parse_bytes(bad).is_err(), "{bad:?} must be refused");
        }
    }

    #[test]
    fn cgroup_paths_and_limits() {
        let v2 = cgroup_dirs("0::/user.slice/app.scope\n", "/r");
        assert_eq!(v2, ["/r/user.slice/app.scope", "/r/user.slice", "/r"]);
        assert_eq!(cgroup_dirs("0::/\n", "/r"), ["/r"]);
        let v1 = cgroup_dirs("4:cpu,cpuacct:/a\n3:memory:/docker/x\n", "/r");
        assert_eq!(v1, ["/r/memory/docker/x", "/r/memory/docker", "/r/memory"]);
        assert_eq!(cgroup_limit("max\n"), None);
        assert_eq!(cgroup_limit("3221225472\n"), Some(3 << 30));
        assert_eq!(cgroup_limit("9223372036854771712\n"), None);
        assert_eq!(
            mem_total("MemTotal:        8048576 kB\nMemFree: 1 kB\n"),
            Some(8_048_576 * 1024)
        );
        // A 3 GiB cgroup: 2.25 GiB less the reserve.
        assert_eq!(
            budget_of_limit(3 << 30),
            (3 << 30) / 4 * 3 - DEFAULT_RESERVE
        );
        // A tiny one keeps half.
        assert_eq!(budget_of_limit(64 << 20), 32 << 20);
    }

    /// The default budget under `ulimit -v` / `ulimit -d`: the room above what is mapped, not
    /// the machine's memory.
    #[test]
    fn address_space_limits_bound_the_default_budget() {
        const G: u64 = 1 << 30;
        const M: u64 = 1 << 20;
        // Neither limit set: no room to respect.
        assert_eq!(rlimit_room(None, 300 * M, None, 10 * M), None);
        // ulimit -v 3 GiB with 1 GiB mapped (and threads to come): 2 GiB of room.
        assert_eq!(rlimit_room(Some(3 * G), G, None, 10 * M), Some(2 * G));
        // ulimit -d 1 GiB with 100 MiB of data: 924 MiB, the smaller of the two.
        assert_eq!(
            rlimit_room(Some(3 * G), G, Some(G), 100 * M),
            Some(G - 100 * M)
        );
        // More mapped than the limit: no room at all.
        assert_eq!(rlimit_room(Some(G), 2 * G, None, 0), Some(0));
        // A 64 GiB machine under ulimit -v 3 GiB: the address space decides.
        assert_eq!(
            combined_budget(Some(64 * G), Some(2 * G)),
            budget_of_limit(2 * G)
        );
        // A 2 GiB cgroup with room for 3: the cgroup decides.
        assert_eq!(
            combined_budget(Some(2 * G), Some(3 * G)),
            budget_of_limit(2 * G)
        );
        assert_eq!(combined_budget(None, None), 0, "no limit anywhere");
        // No room left refuses every session; it is not "0, no limit".
        assert_eq!(combined_budget(Some(64 * G), Some(0)), 1);
        assert_eq!(
            status_bytes(
                "Name:\tx\nVmSize:\t  283368 kB\nVmData:\t 9592 kB\n",
                "VmSize:"
            ),
            283_368 * 1024
        );
        assert_eq!(status_bytes("", "VmData:"), 0);
    }

    /// This process's room follows its own limits: unlimited here unless the test runner set
    /// one, and never more than the soft RLIMIT_AS.
    #[test]
    fn this_process_room_is_within_its_limit() {
        use rustix::process::{Resource, getrlimit};
        match (
            getrlimit(Resource::As).current,
            getrlimit(Resource::Data).current,
        ) {
            (None, None) => assert_eq!(address_space_room(), None),
            (a, d) => {
                let room = address_space_room().expect("a limit is set");
                assert!(room <= a.or(d).unwrap_or(u64::MAX), "{room}");
            }
        }
    }
}
