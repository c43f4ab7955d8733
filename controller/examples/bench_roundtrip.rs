//! Observation → action round trip over iceoryx2 in the wait mode the
//! controller uses in production, beside a loopback-TCP request/response of
//! the same bytes and a bare futex ping-pong (the cross-process wake-up
//! floor), under several CPU placements. Every peer is a separate process
//! (this example re-executed). No row busy-polls.
//!
//! Rows, per placement:
//! - `iceoryx2 ipc (ShmBus)`: production. The controller side is `ShmBus`
//!   itself (publish the 368-byte Observation + notify `<ns>/observation`;
//!   `ppoll` the `<ns>/action` listener's fd until the deadline, drain); the
//!   learner blocks in `Listener::timed_wait` and answers with a 48-byte
//!   Action + notify. Event backend: a Unix datagram socket per listener.
//! - `iceoryx2 sem`: the same ports on `sem::Service` (event backend
//!   a shared-memory POSIX semaphore, i.e. a futex); both sides in
//!   `Listener::blocking_wait` (its `timed_wait` polls, see `mod sem`, so it is
//!   not measured; the controller could not use `blocking_wait`, it has a
//!   deadline: this row is the best case of that backend).
//! - `iceoryx2 futex (timed)`: the same ports on `futex::Service`, an
//!   event trigger of our own (a futex word in the event's shared memory,
//!   `FUTEX_WAIT` with the remaining time); both sides in
//!   `Listener::timed_wait`, the controller side with its deadline: what a
//!   production-capable futex backend would give. Bench-only.
//! - `loopback TCP`: 368 bytes → 48 bytes, TCP_NODELAY, blocking read/write.
//! - `futex ping-pong`: two u32 words in a shared mapping, `FUTEX_WAIT` /
//!   `FUTEX_WAKE`, no payload: two wake-ups and nothing else.
//!
//! Placements: `default` (scheduler's choice), `same` (both processes
//! pinned to CPU 0), `split` (controller side CPU 0, peer CPU 1).
//! `--fifo P` runs both sides SCHED_FIFO at priority P.
//!
//! ```text
//! cargo run -p s2s-controller --example bench_roundtrip -- [--n 10000] [--gap-us 500] \
//!     [--placements default,same,split] [--rows ipc,sem,futex-ice,tcp,futex] [--fifo 80]
//! cargo run -p s2s-controller --example bench_roundtrip -- --timed-wait-check
//! ```
//!
//! `--timed-wait-check`: `Listener::timed_wait` with nothing notified, both
//! backends, 1 ms and 20 ms timeouts: overshoot and the CPU it burns.
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use s2s_controller::clock::monotonic_ns;
use s2s_controller::hist::Histogram;
use s2s_controller::io::Bus;
use s2s_controller::shm_bus::ShmBus;
use s2s_shm::{Action, Observation, services};

const WARM: usize = 200;

/// A service type identical to iceoryx2's `ipc::Service` but for its event
/// backend (`$event`); `$doc` documents it. Must be expanded where the names
/// `Debug`, `Abandonable`, `ZeroCopySend`, `BumpAllocator`, `PoolAllocator`
/// and iceoryx2_cal's concept modules are in scope.
macro_rules! ipc_service_with_event {
    ($doc:literal, $event:ty) => {
        #[doc = $doc]
        #[derive(Debug, Clone)]
        pub struct Service {}

        impl iceoryx2::service::Service for Service {
            type StaticStorage = static_storage::recommended::Ipc;
            type ConfigSerializer = serialize::recommended::Recommended;
            type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
                dynamic_storage::recommended::PersistentIpc<T>;
            type Bag = bag::recommended::Recommended;
            type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
                dynamic_storage::recommended::Ipc<T>;
            type ServiceNameHasher = hash::recommended::Recommended;
            type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
            type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
            type Connection = zero_copy_connection::recommended::Ipc;
            type Event = $event;
            type Monitoring = monitoring::recommended::Ipc;
            type Reactor = reactor::recommended::Ipc;
            type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
                arc_sync_policy::single_threaded::SingleThreaded<T>;
            type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
                dynamic_storage::recommended::Ipc<KeyType>;
            type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
            type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
        }

        impl iceoryx2::service::internal::ServiceInternal<Service> for Service {}
    };
}

mod sem {
    //! `sem::Service`: iceoryx2's `ipc::Service` with one difference, the event
    //! backend: a POSIX semaphore in shared memory (`SemaphoreShmCountingBitSet`,
    //! futex-based) instead of a Unix datagram socket per listener
    //! (`UnixDatagramShmCountingBitSet`, `event::recommended::Ipc`).
    //!
    //! Measured in `controller/BENCHMARKS.md` §3; not adopted (see there). Caveat found here: with this
    //! backend `Listener::timed_wait` is not a futex wait but iceoryx2's
    //! `AdaptiveWait` (10,000 `sched_yield`s, then 100 µs and later 10 ms
    //! nanosleeps, polling `sem_trywait`)
    //! because the semaphore uses the monotonic clock; only `blocking_wait` is a
    //! real sleep, and the listener has no file descriptor to `ppoll`.
    use core::fmt::Debug;
    use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
    use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
    use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
    use iceoryx2_cal::*;

    ipc_service_with_event!(
        "`ipc::Service` with a shared-memory semaphore as the event backend.",
        event::SemaphoreShmCountingBitSet
    );
}

mod futex {
    //! `futex::Service`: `ipc::Service` with an event trigger of our own, a
    //! futex word in the event's shared memory: `notify` = increment +
    //! `FUTEX_WAKE`; `timed_wait` = `FUTEX_WAIT` with the remaining time
    //! (a real sleep with a deadline, unlike the semaphore backend's
    //! polling `timed_wait`). Bench-only: it measures what a
    //! production-capable futex backend would give (see BENCHMARKS.md §3).
    use core::fmt::Debug;
    use core::mem::MaybeUninit;
    use core::ptr::NonNull;
    use core::time::Duration;
    use std::sync::atomic::{AtomicU32, Ordering};

    use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
    use iceoryx2_cal::dynamic_storage::DynamicStorage;
    use iceoryx2_cal::event::common::EventImpl;
    use iceoryx2_cal::event::event_state::EventState;
    use iceoryx2_cal::event::event_state::counting_bit_set::RelocatableCountingBitSet;
    use iceoryx2_cal::event::trigger::{Configuration, HandlerInterface, State, WaiterInterface};
    use iceoryx2_cal::event::{
        FileName, ListenerCreateError, ListenerWaitError, NotifierNotifyError, NotifierOpenError,
        Path,
    };
    use iceoryx2_cal::named_concept::{NamedConceptPathHintRemoveError, NamedConceptRemoveError};
    use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
    use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
    use iceoryx2_cal::*;

    /// The futex word, in the event's shared memory.
    #[derive(Debug)]
    #[repr(C)]
    pub struct FutexMgmt {
        word: AtomicU32,
    }
    // SAFETY: a plain atomic u32, position independent.
    unsafe impl ZeroCopySend for FutexMgmt {}

    fn futex(word: &AtomicU32, op: libc::c_int, val: u32, ts: Option<&libc::timespec>) -> i64 {
        // SAFETY: a valid aligned u32 in shared memory (non-private futex);
        // ts is a valid relative timeout or null.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                word.as_ptr(),
                op,
                val,
                ts.map_or(std::ptr::null(), |t| t as *const libc::timespec),
            )
        }
    }

    /// Notifier side.
    #[derive(Debug)]
    pub struct FutexHandle {
        word: *const AtomicU32,
    }
    // SAFETY: points into the shared event storage, which outlives the handle.
    unsafe impl Send for FutexHandle {}
    // SAFETY: as above; only atomics are touched.
    unsafe impl Sync for FutexHandle {}
    impl Abandonable for FutexHandle {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }

    impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> HandlerInterface<E, FutexMgmt, S>
        for FutexHandle
    {
        fn open(
            _name: &FileName,
            _config: &Configuration,
            mgmt: &FutexMgmt,
        ) -> Result<Self, NotifierOpenError> {
            Ok(FutexHandle { word: &mgmt.word })
        }
        fn notify(&self) -> Result<(), NotifierNotifyError> {
            // SAFETY: see the Send impl.
            let w = unsafe { &*self.word };
            w.fetch_add(1, Ordering::AcqRel);
            futex(w, libc::FUTEX_WAKE, i32::MAX as u32, None);
            Ok(())
        }
    }

    /// Listener side.
    #[derive(Debug)]
    pub struct FutexWaiter {
        word: *const AtomicU32,
    }
    // SAFETY: points into the shared event storage, which outlives the waiter.
    unsafe impl Send for FutexWaiter {}
    // SAFETY: as above; only atomics are touched.
    unsafe impl Sync for FutexWaiter {}
    impl Abandonable for FutexWaiter {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }

    impl FutexWaiter {
        fn word(&self) -> &AtomicU32 {
            // SAFETY: see the Send impl.
            unsafe { &*self.word }
        }
        fn wait(&self, timeout: Option<Duration>) -> Result<(), ListenerWaitError> {
            let deadline = timeout.map(|t| std::time::Instant::now() + t);
            loop {
                if self.word().swap(0, Ordering::AcqRel) != 0 {
                    return Ok(());
                }
                let ts = match deadline {
                    None => None,
                    Some(d) => {
                        let now = std::time::Instant::now();
                        if now >= d {
                            return Ok(());
                        }
                        let r = d - now;
                        Some(libc::timespec {
                            tv_sec: r.as_secs() as libc::time_t,
                            tv_nsec: r.subsec_nanos() as libc::c_long,
                        })
                    }
                };
                if futex(self.word(), libc::FUTEX_WAIT, 0, ts.as_ref()) != 0
                    && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR)
                {
                    return Err(ListenerWaitError::InterruptSignal);
                }
            }
        }
    }

    impl<E: EventState, S: DynamicStorage<State<E, FutexMgmt>>> WaiterInterface<E, FutexMgmt, S>
        for FutexWaiter
    {
        const IS_FILE_DESCRIPTOR_BASED: bool = false;
        unsafe fn remove(
            _name: &FileName,
            _config: &Configuration,
        ) -> Result<bool, NamedConceptRemoveError> {
            Ok(true)
        }
        fn remove_path_hint(_value: &Path) -> Result<(), NamedConceptPathHintRemoveError> {
            Ok(())
        }
        fn create(
            _name: &FileName,
            _config: &Configuration,
            mgmt: &mut MaybeUninit<FutexMgmt>,
        ) -> Result<Self, ListenerCreateError> {
            let m = mgmt.write(FutexMgmt {
                word: AtomicU32::new(0),
            });
            Ok(FutexWaiter { word: &m.word })
        }
        fn try_wait(&self) -> Result<(), ListenerWaitError> {
            self.word().swap(0, Ordering::AcqRel);
            Ok(())
        }
        fn timed_wait(&self, timeout: Duration) -> Result<(), ListenerWaitError> {
            self.wait(Some(timeout))
        }
        fn blocking_wait(&self) -> Result<(), ListenerWaitError> {
            self.wait(None)
        }
        fn empty_buffer(&self) -> Result<(), ListenerWaitError> {
            self.word().store(0, Ordering::Release);
            Ok(())
        }
    }

    type Storage =
        dynamic_storage::posix_shared_memory::Storage<State<RelocatableCountingBitSet, FutexMgmt>>;

    /// The event concept: iceoryx2's generic event over our trigger.
    pub type FutexEvent =
        EventImpl<RelocatableCountingBitSet, FutexMgmt, Storage, FutexHandle, FutexWaiter>;

    ipc_service_with_event!("`ipc::Service` with [`FutexEvent`].", FutexEvent);
}

/// Pins the calling thread to `cpu` (`None`: all CPUs) and optionally makes
/// it SCHED_FIFO.
fn place(cpu: Option<usize>, fifo: i32) {
    // SAFETY: a zeroed cpu_set_t is valid; CPU_SET stays in bounds (< 1024).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        match cpu {
            Some(c) => libc::CPU_SET(c, &mut set),
            None => {
                for c in 0..num_cpus() {
                    libc::CPU_SET(c, &mut set);
                }
            }
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            eprintln!(
                "sched_setaffinity failed: {}",
                std::io::Error::last_os_error()
            );
        }
        let (pol, prio) = if fifo > 0 {
            (libc::SCHED_FIFO, fifo)
        } else {
            (libc::SCHED_OTHER, 0)
        };
        let p = libc::sched_param {
            sched_priority: prio,
        };
        if libc::sched_setscheduler(0, pol, &p) != 0 {
            eprintln!(
                "sched_setscheduler failed: {}",
                std::io::Error::last_os_error()
            );
        }
    }
}

fn num_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

fn ready() {
    println!("ready");
    let _ = std::io::stdout().flush();
}

fn ice_learner<S: Service>(ns: &str, blocking: bool) {
    let cfg = services::config(None);
    let node = NodeBuilder::new().config(&cfg).create::<S>().unwrap();
    let sub = services::observation(&node, ns)
        .unwrap()
        .subscriber_builder()
        .buffer_size(1)
        .create()
        .unwrap();
    let lis = services::observation_event(&node, ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let publ = services::action(&node, ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let noti = services::action_event(&node, ns)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    ready();
    loop {
        let r = if blocking {
            lis.blocking_wait(|_| {})
        } else {
            lis.timed_wait(|_| {}, Duration::from_secs(5))
        };
        if r.is_err() {
            return;
        }
        let mut last = None;
        while let Ok(Some(s)) = sub.receive() {
            last = Some(s.seq);
        }
        if let Some(seq) = last {
            if seq == u64::MAX {
                return;
            }
            let _ = publ.send_copy(Action {
                obs_seq: seq,
                policy_version: 1,
                delta_xyz: [0.0; 3],
                gripper: 0.0,
            });
            let _ = noti.notify();
        }
    }
}

fn child_tcp(port: u16) {
    let l = TcpListener::bind(("127.0.0.1", port)).unwrap();
    ready();
    let (mut s, _) = l.accept().unwrap();
    s.set_nodelay(true).unwrap();
    let mut req = [0u8; 368];
    let resp = [7u8; 48];
    while s.read_exact(&mut req).is_ok() {
        if s.write_all(&resp).is_err() {
            return;
        }
    }
}

/// Two futex words in a shared file mapping: [request, response].
struct FutexPair {
    ptr: *mut AtomicU32,
}

impl FutexPair {
    fn open(path: &str, create: bool) -> Self {
        let f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(create)
            .truncate(false)
            .open(path)
            .unwrap();
        f.set_len(4096).unwrap();
        use std::os::fd::AsRawFd;
        // SAFETY: mapping a 4 KiB file we just sized, shared, read/write.
        let p = unsafe {
            libc::mmap(
                std::ptr::null_mut(),
                4096,
                libc::PROT_READ | libc::PROT_WRITE,
                libc::MAP_SHARED,
                f.as_raw_fd(),
                0,
            )
        };
        assert_ne!(p, libc::MAP_FAILED);
        FutexPair { ptr: p.cast() }
    }
    fn word(&self, i: usize) -> &AtomicU32 {
        // SAFETY: the mapping is 4 KiB, i < 2, alive as long as self.
        unsafe { &*self.ptr.add(i * 16) }
    }
    fn wait(&self, i: usize, val: u32) {
        // SAFETY: a valid aligned u32 in shared memory; no timeout.
        unsafe {
            libc::syscall(
                libc::SYS_futex,
                self.word(i).as_ptr(),
                libc::FUTEX_WAIT,
                val,
                std::ptr::null::<libc::timespec>(),
            )
        };
    }
    fn wake(&self, i: usize) {
        // SAFETY: a valid aligned u32 in shared memory.
        unsafe { libc::syscall(libc::SYS_futex, self.word(i).as_ptr(), libc::FUTEX_WAKE, 1) };
    }
}

fn child_futex(path: &str) {
    let f = FutexPair::open(path, false);
    ready();
    let mut last = 0;
    loop {
        let mut v = f.word(0).load(Ordering::Acquire);
        while v == last {
            f.wait(0, last);
            v = f.word(0).load(Ordering::Acquire);
        }
        last = v;
        f.word(1).store(v, Ordering::Release);
        f.wake(1);
        if v == u32::MAX {
            return;
        }
    }
}

fn spawn_child(args: &[String]) -> std::process::Child {
    let mut c = Command::new(std::env::current_exe().unwrap())
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 6];
    c.stdout.as_mut().unwrap().read_exact(&mut buf).unwrap();
    assert_eq!(&buf, b"ready\n");
    c
}

fn report(placement: &str, name: &str, h: &Histogram, missed: usize) -> u64 {
    println!(
        "{placement:<8} {name:<24} n {:>6}  p50 {:>6.1} µs  p99 {:>6.1} µs  p99.9 {:>7.1} µs  max {:>8.1} µs{}",
        h.count(),
        h.percentile(50.0) as f64 / 1e3,
        h.percentile(99.0) as f64 / 1e3,
        h.percentile(99.9) as f64 / 1e3,
        h.max() as f64 / 1e3,
        if missed > 0 {
            format!("  ({missed} unanswered within 100 ms)")
        } else {
            String::new()
        }
    );
    h.percentile(99.0)
}

/// Steal ticks (USER_HZ) summed over CPUs, from /proc/stat.
fn steal_ticks() -> u64 {
    let s = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    s.lines()
        .next()
        .and_then(|l| l.split_whitespace().nth(8))
        .and_then(|v| v.parse().ok())
        .unwrap_or(0)
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .unwrap_or_default()
        .split_whitespace()
        .take(3)
        .collect::<Vec<_>>()
        .join(" ")
}

struct Run {
    n: usize,
    gap: Duration,
}

fn row_ipc(r: &Run, child_args: &[String]) -> (Histogram, usize) {
    let ns = format!("s2s-bench-rt-ipc-{}-{}", std::process::id(), monotonic_ns());
    let cfg = services::config(None);
    let mut bus = ShmBus::open(&cfg, &ns).unwrap();
    let mut a = vec!["--child".into(), "ipc".into(), ns.clone()];
    a.extend_from_slice(child_args);
    let mut child = spawn_child(&a);
    std::thread::sleep(Duration::from_millis(100));
    let mut h = Histogram::new();
    let mut missed = 0;
    for i in 0..(r.n + WARM) {
        let obs = Observation {
            seq: i as u64 + 1,
            ..Default::default()
        };
        let t0 = monotonic_ns();
        bus.publish_observation(&obs);
        let w = bus.wait_action(obs.seq, 100_000_000);
        let t1 = monotonic_ns();
        if w.fresh.is_none() {
            missed += 1;
        } else if i >= WARM {
            h.record(t1 - t0);
        }
        std::thread::sleep(r.gap);
    }
    bus.publish_observation(&Observation {
        seq: u64::MAX,
        ..Default::default()
    });
    let _ = child.wait();
    (h, missed)
}

/// The iceoryx2 round trip on service type `S` with the ports opened
/// directly: `timed`: the controller side waits in `Listener::timed_wait`
/// with the time left to a 100 ms deadline, else in `blocking_wait`.
fn row_generic<S: Service>(
    r: &Run,
    child_args: &[String],
    kind: &str,
    timed: bool,
) -> (Histogram, usize) {
    let ns = format!(
        "s2s-bench-rt-{kind}-{}-{}",
        std::process::id(),
        monotonic_ns()
    );
    let cfg = services::config(None);
    let node = NodeBuilder::new().config(&cfg).create::<S>().unwrap();
    let publ = services::observation(&node, &ns)
        .unwrap()
        .publisher_builder()
        .create()
        .unwrap();
    let noti = services::observation_event(&node, &ns)
        .unwrap()
        .notifier_builder()
        .create()
        .unwrap();
    let sub = services::action(&node, &ns)
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let lis = services::action_event(&node, &ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let mut a = vec!["--child".into(), kind.into(), ns.clone()];
    a.extend_from_slice(child_args);
    let mut child = spawn_child(&a);
    std::thread::sleep(Duration::from_millis(100));
    let mut h = Histogram::new();
    let mut missed = 0;
    for i in 0..(r.n + WARM) {
        let seq = i as u64 + 1;
        let t0 = monotonic_ns();
        let deadline = t0 + 100_000_000;
        let _ = publ.send_copy(Observation {
            seq,
            ..Default::default()
        });
        let _ = noti.notify();
        let mut ok = false;
        'wait: loop {
            while let Ok(Some(s)) = sub.receive() {
                if s.obs_seq == seq {
                    ok = true;
                    break 'wait;
                }
            }
            if timed {
                let now = monotonic_ns();
                if now >= deadline {
                    break;
                }
                let _ = lis.timed_wait(|_| {}, Duration::from_nanos(deadline - now));
            } else {
                let _ = lis.blocking_wait(|_| {});
            }
        }
        let t1 = monotonic_ns();
        if !ok {
            missed += 1;
        } else if i >= WARM {
            h.record(t1 - t0);
        }
        std::thread::sleep(r.gap);
    }
    let _ = publ.send_copy(Observation {
        seq: u64::MAX,
        ..Default::default()
    });
    let _ = noti.notify();
    let _ = child.wait();
    (h, missed)
}

fn row_tcp(r: &Run, child_args: &[String]) -> (Histogram, usize) {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut a = vec!["--child".into(), "tcp".into(), port.to_string()];
    a.extend_from_slice(child_args);
    let mut child = spawn_child(&a);
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_nodelay(true).unwrap();
    let req = [1u8; 368];
    let mut resp = [0u8; 48];
    let mut h = Histogram::new();
    for i in 0..(r.n + WARM) {
        let t0 = monotonic_ns();
        s.write_all(&req).unwrap();
        s.read_exact(&mut resp).unwrap();
        let t1 = monotonic_ns();
        if i >= WARM {
            h.record(t1 - t0);
        }
        std::thread::sleep(r.gap);
    }
    drop(s);
    let _ = child.wait();
    (h, 0)
}

fn row_futex(r: &Run, child_args: &[String]) -> (Histogram, usize) {
    let path = format!("/dev/shm/s2s-bench-futex-{}", std::process::id());
    let _ = std::fs::remove_file(&path);
    let f = FutexPair::open(&path, true);
    let mut a = vec!["--child".into(), "futex".into(), path.clone()];
    a.extend_from_slice(child_args);
    let mut child = spawn_child(&a);
    let mut h = Histogram::new();
    let total = r.n + WARM;
    for i in 0..=total {
        let v = if i == total { u32::MAX } else { i as u32 + 1 };
        let t0 = monotonic_ns();
        f.word(0).store(v, Ordering::Release);
        f.wake(0);
        loop {
            let got = f.word(1).load(Ordering::Acquire);
            if got == v {
                break;
            }
            f.wait(1, got);
        }
        let t1 = monotonic_ns();
        if i >= WARM && i < total {
            h.record(t1 - t0);
        }
        std::thread::sleep(r.gap);
    }
    let _ = child.wait();
    let _ = std::fs::remove_file(&path);
    (h, 0)
}

/// CPU time of this thread, ns.
fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec out-pointer.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// `Listener::timed_wait(timeout)` with nothing notified: how late it
/// returns, and how much CPU it burns meanwhile (≈ 100 %: it polls).
fn timed_wait_check<S: Service>(name: &str, timeout: Duration, n: usize) {
    let ns = format!("s2s-bench-tw-{}-{}", std::process::id(), monotonic_ns());
    let cfg = services::config(None);
    let node = NodeBuilder::new().config(&cfg).create::<S>().unwrap();
    let lis = services::action_event(&node, &ns)
        .unwrap()
        .listener_builder()
        .create()
        .unwrap();
    let mut h = Histogram::new();
    let (cpu0, t0) = (thread_cpu_ns(), monotonic_ns());
    for _ in 0..n {
        let a = monotonic_ns();
        let _ = lis.timed_wait(|_| {}, timeout);
        h.record((monotonic_ns() - a).saturating_sub(timeout.as_nanos() as u64));
    }
    let cpu = (thread_cpu_ns() - cpu0) as f64 / (monotonic_ns() - t0) as f64;
    println!(
        "timed_wait({} µs) {name:<10} n {n}  overshoot p50 {:>7.1} µs  p99 {:>7.1} µs  max {:>8.1} µs  CPU {:>5.1} % of wall",
        timeout.as_micros(),
        h.percentile(50.0) as f64 / 1e3,
        h.percentile(99.0) as f64 / 1e3,
        h.max() as f64 / 1e3,
        cpu * 100.0
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--timed-wait-check") {
        set_log_level_from_env_or(LogLevel::Warn);
        println!("load {}", loadavg());
        for us in [1000u64, 20_000] {
            let t = Duration::from_micros(us);
            timed_wait_check::<ipc::Service>("ipc", t, 200);
            timed_wait_check::<sem::Service>("sem", t, 200);
            timed_wait_check::<futex::Service>("futex", t, 200);
        }
        return;
    }
    set_log_level_from_env_or(LogLevel::Warn);
    if args.get(1).map(String::as_str) == Some("--child") {
        // --child KIND ARG CPU FIFO
        let cpu: i64 = args[4].parse().unwrap();
        let fifo: i32 = args[5].parse().unwrap();
        place((cpu >= 0).then_some(cpu as usize), fifo);
        match args[2].as_str() {
            "ipc" => ice_learner::<ipc::Service>(&args[3], false),
            "sem" => ice_learner::<sem::Service>(&args[3], true),
            "futex-ice" => ice_learner::<futex::Service>(&args[3], false),
            "tcp" => child_tcp(args[3].parse().unwrap()),
            "futex" => child_futex(&args[3]),
            k => panic!("unknown child {k}"),
        }
        return;
    }
    let mut n = 10_000usize;
    let mut gap_us = 500u64;
    let mut placements = "default,same,split".to_string();
    let mut rows = "ipc,sem,futex-ice,tcp,futex".to_string();
    let mut fifo = 0i32;
    let mut a = args.iter().skip(1);
    while let Some(x) = a.next() {
        let v = a.next().expect("value");
        match x.as_str() {
            "--n" => n = v.parse().unwrap(),
            "--gap-us" => gap_us = v.parse().unwrap(),
            "--placements" => placements = v.clone(),
            "--rows" => rows = v.clone(),
            "--fifo" => fifo = v.parse().unwrap(),
            _ => panic!("unknown {x}"),
        }
    }
    let run = Run {
        n,
        gap: Duration::from_micros(gap_us),
    };
    let split_cpu = if num_cpus() > 1 { 1 } else { 0 };
    println!(
        "n {n}, gap {gap_us} µs, {} CPUs, fifo {fifo}, load at start {}",
        num_cpus(),
        loadavg()
    );
    for p in placements.split(',') {
        let (me, peer): (Option<usize>, i64) = match p {
            "default" => (None, -1),
            "same" => (Some(0), 0),
            "split" => (Some(0), split_cpu as i64),
            _ => panic!("unknown placement {p}"),
        };
        place(me, fifo);
        let child_args = [peer.to_string(), fifo.to_string()];
        let steal0 = steal_ticks();
        let t0 = monotonic_ns();
        let mut p99 = std::collections::BTreeMap::new();
        for r in rows.split(',') {
            let (h, missed) = match r {
                "ipc" => row_ipc(&run, &child_args),
                "sem" => row_generic::<sem::Service>(&run, &child_args, "sem", false),
                "futex-ice" => row_generic::<futex::Service>(&run, &child_args, "futex-ice", true),
                "tcp" => row_tcp(&run, &child_args),
                "futex" => row_futex(&run, &child_args),
                _ => panic!("unknown row {r}"),
            };
            let name = match r {
                "ipc" => "iceoryx2 ipc (ShmBus)",
                "sem" => "iceoryx2 sem (blocking)",
                "futex-ice" => "iceoryx2 futex (timed)",
                "tcp" => "loopback TCP",
                _ => "futex ping-pong",
            };
            p99.insert(r, report(p, name, &h, missed));
        }
        let secs = (monotonic_ns() - t0) as f64 / 1e9;
        let steal_ms = (steal_ticks() - steal0) * 10;
        let ratio = |a: &str| match (p99.get(a), p99.get("tcp")) {
            (Some(&x), Some(&t)) => format!("{:.2}", x as f64 / t.max(1) as f64),
            _ => "-".into(),
        };
        println!(
            "{p:<8} p99/TCP: ipc {} sem {} futex-ice {} futex {}  (target ipc ≤ 0.2 and ≤ 50 µs) | {secs:.1} s, steal {steal_ms} ms, load {}",
            ratio("ipc"),
            ratio("sem"),
            ratio("futex-ice"),
            ratio("futex"),
            loadavg()
        );
    }
}
