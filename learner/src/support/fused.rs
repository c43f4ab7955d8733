//! Running the fused kernels of `s2s-kernels` on libtorch tensors: the
//! tensors' data as slices ([`f32s`], [`f32s_mut`]), and libtorch's OpenMP
//! team as the kernels' workers ([`TorchTeam`]).
//!
//! libtorch's CPU ops run on libgomp's team of `tch::get_num_threads()`
//! threads, and after each op the team spins for a while, waiting for the
//! next. Threads of our own, started next to it, would fight those
//! spinners for the cores (measured: with 2 scoped threads per kernel the
//! E = 10 update got slower than with one). So the kernels' row parts run
//! on that same team, entered the way compiled `#pragma omp parallel` code
//! enters it: `GOMP_parallel`, libgomp's stable C ABI, looked up in the
//! process (libtorch loads libgomp). Without libgomp, or with one thread,
//! everything runs on the calling thread.
use std::any::Any;
use std::ffi::{c_int, c_uint, c_void};
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::{Mutex, OnceLock};
use tch::{Device, Kind, Tensor};

/// Whether `t` is a contiguous CPU f32 tensor (what the kernels take).
pub fn is_cpu_f32(t: &Tensor) -> bool {
    t.kind() == Kind::Float && t.device() == Device::Cpu && t.is_contiguous()
}

/// The data of a contiguous CPU f32 tensor. Panics on any other tensor.
pub fn f32s(t: &Tensor) -> &[f32] {
    assert!(
        is_cpu_f32(t),
        "fused kernels need contiguous CPU f32 tensors, got {:?} on {:?}",
        t.kind(),
        t.device()
    );
    let n = t.numel();
    if n == 0 {
        return &[];
    }
    // SAFETY: a contiguous CPU f32 tensor of `n` elements starts at
    // `data_ptr`; the slice borrows `t`, which keeps its storage alive and,
    // being borrowed, cannot be resized through this handle meanwhile.
    unsafe { std::slice::from_raw_parts(t.data_ptr() as *const f32, n) }
}

/// The data of a contiguous CPU f32 tensor, to write in place. The caller
/// makes sure that nothing else reads or writes that storage while the
/// slice lives (a tensor just allocated, or a parameter during its
/// optimiser step).
pub fn f32s_mut(t: &mut Tensor) -> &mut [f32] {
    let n = t.numel();
    if n == 0 {
        return &mut [];
    }
    let _ = f32s(t);
    // SAFETY: as in `f32s`; the exclusive borrow and the caller's promise
    // above make the slice the storage's one view while it lives.
    unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
}

type Body = extern "C" fn(*mut c_void);
type ParallelFn = unsafe extern "C" fn(Body, *mut c_void, c_uint, c_uint);
type IntFn = unsafe extern "C" fn() -> c_int;

struct Gomp {
    parallel: ParallelFn,
    thread_num: IntFn,
    num_threads: IntFn,
}

/// libgomp's entry points, if the process has them.
fn gomp() -> Option<&'static Gomp> {
    static G: OnceLock<Option<Gomp>> = OnceLock::new();
    G.get_or_init(|| {
        let find = |name: &std::ffi::CStr| {
            // SAFETY: dlsym with RTLD_DEFAULT only searches the loaded
            // objects for a symbol; a null result means absent.
            let p = unsafe { libc::dlsym(libc::RTLD_DEFAULT, name.as_ptr()) };
            (!p.is_null()).then_some(p)
        };
        let parallel = find(c"GOMP_parallel")?;
        let thread_num = find(c"omp_get_thread_num")?;
        let num_threads = find(c"omp_get_num_threads")?;
        // SAFETY: these are libgomp's exported functions with these C
        // signatures (GOMP_parallel: fn, data, num_threads, flags).
        unsafe {
            Some(Gomp {
                parallel: std::mem::transmute::<*mut c_void, ParallelFn>(parallel),
                thread_num: std::mem::transmute::<*mut c_void, IntFn>(thread_num),
                num_threads: std::mem::transmute::<*mut c_void, IntFn>(num_threads),
            })
        }
    })
    .as_ref()
}

/// The team libtorch's ops use on this thread: `tch::get_num_threads()`
/// workers (one, on the calling thread, where libgomp is absent).
#[derive(Debug, Clone, Copy)]
pub struct TorchTeam {
    threads: usize,
}

impl TorchTeam {
    /// The team at libtorch's current thread setting.
    pub fn current() -> Self {
        let threads = if gomp().is_some() {
            tch::get_num_threads().max(1) as usize
        } else {
            1
        };
        Self { threads }
    }
}

/// A seed drawn from libtorch's default generator (so that kernels drawing
/// random numbers repeat under `tch::manual_seed`, as libtorch's own do).
pub fn torch_seed() -> u64 {
    tch::no_grad(|| Tensor::randint(i64::MAX, [1], (Kind::Int64, Device::Cpu)).int64_value(&[0]))
        as u64
}

struct Ctx<'a> {
    job: &'a (dyn Fn(usize) + Sync),
    parts: usize,
    gomp: &'static Gomp,
    panic: Mutex<Option<Box<dyn Any + Send>>>,
}

extern "C" fn body(data: *mut c_void) {
    // SAFETY: `data` is the `Ctx` that `run` passed to GOMP_parallel; it
    // lives until GOMP_parallel returns, after every worker has left here.
    let ctx = unsafe { &*(data as *const Ctx<'_>) };
    // SAFETY: libgomp's thread queries, called inside its parallel region.
    let (tid, team) = unsafe { ((ctx.gomp.thread_num)(), (ctx.gomp.num_threads)()) };
    let (tid, team) = (tid.max(0) as usize, team.max(1) as usize);
    // A team smaller than asked (nested, or libgomp's choice) still does
    // every part.
    for i in (tid..ctx.parts).step_by(team) {
        // No unwinding through libgomp: keep the panic, re-raise after.
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| (ctx.job)(i))) {
            *ctx.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(p);
        }
    }
}

impl s2s_kernels::Parallel for TorchTeam {
    fn threads(&self) -> usize {
        self.threads
    }

    fn run(&self, job: &(dyn Fn(usize) + Sync)) {
        let gomp = match gomp() {
            Some(g) if self.threads > 1 => g,
            _ => {
                (0..self.threads).for_each(job);
                return;
            }
        };
        let ctx = Ctx {
            job,
            parts: self.threads,
            gomp,
            panic: Mutex::new(None),
        };
        // SAFETY: `body` only reads `ctx`, which outlives the call.
        unsafe {
            (gomp.parallel)(
                body,
                &ctx as *const Ctx<'_> as *mut c_void,
                self.threads as c_uint,
                0,
            )
        };
        if let Some(p) = ctx.panic.into_inner().unwrap_or_else(|e| e.into_inner()) {
            resume_unwind(p);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use s2s_kernels::Parallel;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// Every part runs exactly once, on libtorch's team (libgomp is in this
    /// test binary: libtorch links it), and a worker's panic reaches the
    /// caller instead of unwinding through C.
    #[test]
    fn every_part_runs_once_and_panics_come_back() {
        let _g = crate::torch_rng_lock();
        assert!(
            gomp().is_some(),
            "libtorch's libgomp should be in the process"
        );
        let before = tch::get_num_threads();
        tch::set_num_threads(2);
        let team = TorchTeam::current();
        assert_eq!(team.threads(), 2);
        let hits: Vec<AtomicUsize> = (0..2).map(|_| AtomicUsize::new(0)).collect();
        let tids = Mutex::new(Vec::new());
        team.run(&|i| {
            hits[i].fetch_add(1, Ordering::SeqCst);
            // SAFETY: inside the parallel region.
            tids.lock()
                .unwrap()
                .push(unsafe { (gomp().unwrap().thread_num)() });
        });
        assert!(hits.iter().all(|h| h.load(Ordering::SeqCst) == 1));
        let mut t = tids.into_inner().unwrap();
        t.sort();
        assert_eq!(t, vec![0, 1], "both OpenMP threads took a part");
        let r = std::panic::catch_unwind(|| team.run(&|i| assert!(i != 1, "part one fails")));
        tch::set_num_threads(before);
        let msg = r.expect_err("the panic came back");
        let msg = (msg.downcast_ref::<String>().map(String::as_str))
            .or_else(|| msg.downcast_ref::<&str>().copied())
            .unwrap_or("");
        assert!(msg.contains("part one fails"), "{msg}");
    }
}
