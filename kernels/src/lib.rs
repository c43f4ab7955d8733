//! Fused CPU row kernels of a stacked LayerNorm MLP layer (the learner's
//! critic ensemble).
//!
//! A hidden layer of the critic is `a = relu(LN(z)·g + β)` on rows of
//! `z = a_prev·W + b`. Written with tensor ops, that is five passes over the
//! `[E·B, H]` activations forward and about nine backward (LayerNorm,
//! multiply, add, ReLU, their backwards and the parameter-gradient
//! reductions), each its own dispatch and, under autograd, its own saved
//! tensor. Here each row is read once into L1 and everything happens there:
//!
//! * [`ln_relu_forward`]: statistics, normalisation, affine, ReLU, and for
//!   the last hidden layer also the scalar head `q = a·w + b` (so the
//!   `[E, H, 1]` matmul and its activations are never materialised);
//! * [`ln_relu_backward`]: the head's outer product (or the upstream
//!   gradient), ReLU mask, affine, LayerNorm backward, and the gradients of
//!   g, β, the preceding linear layer's bias and the head.
//!
//! * [`adam_step`]: one Adam step (PyTorch's single-tensor formula) in one
//!   pass over parameter, gradient and moments, instead of eight tensor ops.
//!
//! * [`dropout_mask`]: a dropout mask from a counter-based hash, in
//!   parallel and the same for any split (libtorch's `bernoulli_` draws it
//!   one element at a time from a Mersenne twister, on one thread).
//!
//! The matmuls stay with libtorch (its sgemm is near the core's peak). Data
//! are row-major `f32` slices: `heads` blocks of `rows` rows of `width`;
//! head `e`'s parameters are `[e·width .. (e+1)·width]`. The kernels split
//! the rows over the workers of a [`Parallel`] (each part with its own
//! partial gradients, summed at the end) and use AVX2 when the CPU has it.
//! The learner runs them on libtorch's own OpenMP team, so that they do not
//! compete with its spinning workers for the cores.

// The loops index several slices by one column or lane on purpose: that
// is the shape LLVM vectorises.
#![allow(clippy::needless_range_loop)]

/// Where a kernel's row parts run.
pub trait Parallel: Sync {
    /// The workers [`Parallel::run`] uses.
    fn threads(&self) -> usize;
    /// Calls `job(i)` exactly once for every `i < threads()`, concurrently
    /// where it can, and returns when every call has.
    fn run(&self, job: &(dyn Fn(usize) + Sync));
}

/// Everything on the calling thread.
#[derive(Debug, Clone, Copy, Default)]
pub struct Serial;

impl Parallel for Serial {
    fn threads(&self) -> usize {
        1
    }
    fn run(&self, job: &(dyn Fn(usize) + Sync)) {
        job(0)
    }
}

/// `n` scoped threads per call (the caller is one of them).
#[derive(Debug, Clone, Copy)]
pub struct Scoped(pub usize);

impl Parallel for Scoped {
    fn threads(&self) -> usize {
        self.0.max(1)
    }
    fn run(&self, job: &(dyn Fn(usize) + Sync)) {
        std::thread::scope(|s| {
            for i in 1..self.threads() {
                s.spawn(move || job(i));
            }
            job(0);
        });
    }
}

/// Runs `job` on every part of `parts` (one value per part), over `par`.
fn run_parts<T: Send>(par: &dyn Parallel, parts: &mut [T], job: impl Fn(&mut T) + Sync) {
    if parts.len() == 1 {
        job(&mut parts[0]);
        return;
    }
    let cells: Vec<std::sync::Mutex<&mut T>> =
        parts.iter_mut().map(std::sync::Mutex::new).collect();
    par.run(&|i| {
        if let Some(c) = cells.get(i) {
            // Each part is locked by its one worker only: never contended.
            let mut part = c.lock().unwrap_or_else(|p| p.into_inner());
            job(&mut part);
        }
    });
}

/// The layout of a stacked layer's activations: `heads` blocks of `rows`
/// rows, each `width` wide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shape {
    /// Stacked heads E.
    pub heads: usize,
    /// Rows per head (the batch B).
    pub rows: usize,
    /// Row width H.
    pub width: usize,
}

impl Shape {
    /// Rows of all heads.
    pub fn total_rows(&self) -> usize {
        self.heads * self.rows
    }

    /// Elements of all heads.
    pub fn len(&self) -> usize {
        self.total_rows() * self.width
    }

    /// Whether there are no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A layer's LayerNorm affine, per head: `gain`, `bias` `[heads·width]`.
#[derive(Debug, Clone, Copy)]
pub struct Affine<'a> {
    /// g.
    pub gain: &'a [f32],
    /// β.
    pub bias: &'a [f32],
}

/// The scalar head `q = a·w + b` after the last hidden layer: `w`
/// `[heads·width]`, `b` `[heads]`.
#[derive(Debug, Clone, Copy)]
pub struct Head<'a> {
    /// w.
    pub w: &'a [f32],
    /// b.
    pub b: &'a [f32],
}

/// Where the forward's activations go.
pub enum Out<'a> {
    /// `a` itself `[heads·rows·width]` (a layer another matmul follows).
    Act(&'a mut [f32]),
    /// `a·mask` (dropout after the ReLU; the mask as [`dropout_mask`]
    /// makes it, `[heads·rows·width]`).
    Dropped(&'a mut [f32], &'a [f32]),
    /// Only the head's `q = a·w + b` `[heads·rows]` (the last hidden layer).
    Head(Head<'a>, &'a mut [f32]),
}

/// What flows into the backward from above.
#[derive(Debug, Clone, Copy)]
pub enum Upstream<'a> {
    /// ∂L/∂a `[heads·rows·width]`.
    Act(&'a [f32]),
    /// ∂L/∂(a·mask) and the forward's dropout mask.
    Dropped(&'a [f32], &'a [f32]),
    /// The head and ∂L/∂q `[heads·rows]` (so ∂L/∂a = ∂L/∂q · w).
    Head(Head<'a>, &'a [f32]),
}

/// Parameter gradients a backward adds into (each `[heads·width]`, the
/// head's bias `[heads]`); the caller zeroes them.
pub struct Grads<'a> {
    /// ∂L/∂g.
    pub gain: &'a mut [f32],
    /// ∂L/∂β.
    pub bias: &'a mut [f32],
    /// ∂L/∂b of the linear layer that made `z`.
    pub lin_bias: &'a mut [f32],
    /// ∂L/∂w, ∂L/∂b of the head, with [`Upstream::Head`] only.
    pub head: Option<(&'a mut [f32], &'a mut [f32])>,
}

/// A kernel's inputs did not fit together.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeError(pub String);

impl std::fmt::Display for ShapeError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "kernel shapes: {}", self.0)
    }
}

impl std::error::Error for ShapeError {}

fn check(what: &str, got: usize, want: usize) -> Result<(), ShapeError> {
    if got == want {
        Ok(())
    } else {
        Err(ShapeError(format!(
            "{what} has {got} elements, expected {want}"
        )))
    }
}

fn check_affine(shape: Shape, affine: Affine<'_>) -> Result<(), ShapeError> {
    check("gain", affine.gain.len(), shape.heads * shape.width)?;
    check("bias", affine.bias.len(), shape.heads * shape.width)
}

fn check_dropped(what: &str, a: &[f32], mask: &[f32], n: usize) -> Result<(), ShapeError> {
    check(what, a.len(), n)?;
    check("dropout mask", mask.len(), n)
}

fn check_head(shape: Shape, hd: Head<'_>, what: &str, q: &[f32]) -> Result<(), ShapeError> {
    check("head w", hd.w.len(), shape.heads * shape.width)?;
    check("head b", hd.b.len(), shape.heads)?;
    check(what, q.len(), shape.total_rows())
}

/// Forward of `relu(LN(z + b)·g + β)` on every row of `z` (LayerNorm
/// without its own affine, ε `eps`; `lin_bias` is the bias `b`
/// `[heads·width]` of the linear layer that made `z`, added here rather
/// than by a separate pass over `z`, or none when `z` has it). In place: `z` becomes n̂ = (z − μ)/σ, which
/// the backward needs; `rstd` gets 1/σ per row `[heads·rows]`. The
/// activations go to `out`.
#[allow(clippy::too_many_arguments)]
pub fn ln_relu_forward(
    shape: Shape,
    z: &mut [f32],
    lin_bias: Option<&[f32]>,
    affine: Affine<'_>,
    eps: f32,
    rstd: &mut [f32],
    out: Out<'_>,
    par: &dyn Parallel,
) -> Result<(), ShapeError> {
    let (n, h, e) = (shape.len(), shape.width, shape.heads);
    check("z", z.len(), n)?;
    check("rstd", rstd.len(), shape.total_rows())?;
    check_affine(shape, affine)?;
    if let Some(lb) = lin_bias {
        check("linear bias", lb.len(), e * h)?;
    }
    match &out {
        Out::Act(a) => check("out", a.len(), n)?,
        Out::Dropped(a, m) => check_dropped("out", a, m, n)?,
        Out::Head(hd, q) => check_head(shape, *hd, "q", q)?,
    }
    if n == 0 {
        return Ok(());
    }
    let parts = split(shape.total_rows(), par.threads(), ROWS_PER_PART);
    // Each part gets disjoint row ranges of every output.
    let zs = chunks_mut(z, &parts, h);
    let rs = chunks_mut(rstd, &parts, 1);
    let outs: Vec<OutPart<'_>> = match out {
        Out::Act(a) => chunks_mut(a, &parts, h)
            .into_iter()
            .map(|a| OutPart::Act(a, None))
            .collect(),
        Out::Dropped(a, m) => chunks_mut(a, &parts, h)
            .into_iter()
            .map(|a| OutPart::Act(a, Some(m)))
            .collect(),
        Out::Head(hd, q) => chunks_mut(q, &parts, 1)
            .into_iter()
            .map(|q| OutPart::Head(hd, q))
            .collect(),
    };
    let mut work: Vec<_> = parts
        .iter()
        .zip(zs)
        .zip(rs)
        .zip(outs)
        .map(|(((p, z), r), o)| (p.0, z, r, o))
        .collect();
    run_parts(par, &mut work, |(first, z, rstd, out)| {
        forward_rows(shape, *first, z, lin_bias, affine, eps, rstd, out)
    });
    Ok(())
}

/// Backward of [`ln_relu_forward`]: from n̂ (`norm`), `rstd` and what flows
/// from above, writes ∂L/∂z into `dz` and, when `grads` is given, adds the
/// parameter gradients into it.
#[allow(clippy::too_many_arguments)]
pub fn ln_relu_backward(
    shape: Shape,
    norm: &[f32],
    rstd: &[f32],
    affine: Affine<'_>,
    up: Upstream<'_>,
    dz: &mut [f32],
    grads: Option<Grads<'_>>,
    par: &dyn Parallel,
) -> Result<(), ShapeError> {
    let (n, h, e) = (shape.len(), shape.width, shape.heads);
    check("norm", norm.len(), n)?;
    check("rstd", rstd.len(), shape.total_rows())?;
    check("dz", dz.len(), n)?;
    check_affine(shape, affine)?;
    match up {
        Upstream::Act(d) => check("upstream", d.len(), n)?,
        Upstream::Dropped(d, m) => check_dropped("upstream", d, m, n)?,
        Upstream::Head(hd, dq) => check_head(shape, hd, "dq", dq)?,
    }
    if let Some(g) = &grads {
        check("grad gain", g.gain.len(), e * h)?;
        check("grad bias", g.bias.len(), e * h)?;
        check("grad lin_bias", g.lin_bias.len(), e * h)?;
        match (&g.head, up) {
            (Some((w, b)), Upstream::Head(..)) => {
                check("grad head w", w.len(), e * h)?;
                check("grad head b", b.len(), e)?;
            }
            (None, Upstream::Act(_) | Upstream::Dropped(..)) => {}
            (Some(_), Upstream::Act(_) | Upstream::Dropped(..)) => {
                return Err(ShapeError("head gradients without a head upstream".into()));
            }
            (None, Upstream::Head(..)) => {
                return Err(ShapeError("a head upstream needs head gradients".into()));
            }
        }
    }
    if n == 0 {
        return Ok(());
    }
    let parts = split(shape.total_rows(), par.threads(), ROWS_PER_PART);
    let want = grads.is_some();
    let dzs = chunks_mut(dz, &parts, h);
    let mut work: Vec<(usize, &mut [f32], Partial)> = parts
        .iter()
        .zip(dzs)
        .map(|(p, d)| (p.0, d, Partial::new(shape, want)))
        .collect();
    run_parts(par, &mut work, |(first, dz, acc)| {
        backward_rows(shape, *first, norm, rstd, affine, up, dz, acc)
    });
    let partials: Vec<Partial> = work.into_iter().map(|(_, _, p)| p).collect();
    if let Some(g) = grads {
        for p in &partials {
            add(g.gain, &p.gain);
            add(g.bias, &p.bias);
            add(g.lin_bias, &p.lin_bias);
        }
        if let Some((w, b)) = g.head {
            for p in &partials {
                add(w, &p.head_w);
                add(b, &p.head_b);
            }
        }
    }
    Ok(())
}

/// Fills `mask` with an inverted-dropout mask: each element independently
/// 0 with probability `p`, else 1/(1 − p). Element `i` depends only on
/// `seed` and `i` (SplitMix64's finaliser of `seed + ⌊i/2⌋·φ`, one 32-bit
/// half per element), so the mask is the same however the work is split.
pub fn dropout_mask(
    mask: &mut [f32],
    p: f32,
    seed: u64,
    par: &dyn Parallel,
) -> Result<(), ShapeError> {
    if !(0.0..1.0).contains(&p) {
        return Err(ShapeError(format!(
            "dropout probability {p} is outside [0, 1)"
        )));
    }
    let keep = 1.0 / (1.0 - p);
    // Dropped when the 32-bit draw is below p·2³².
    let below = (p as f64 * 4_294_967_296.0) as u64;
    const BLOCK: usize = 1 << 14;
    let n = mask.len();
    let parts: Vec<(usize, usize)> = split(n.div_ceil(BLOCK), par.threads(), 1)
        .into_iter()
        .map(|(b, k)| {
            let start = (b * BLOCK).min(n);
            (start, ((b + k) * BLOCK).min(n) - start)
        })
        .collect();
    let chunks = chunks_mut(mask, &parts, 1);
    let mut work: Vec<_> = parts.iter().map(|p| p.0).zip(chunks).collect();
    run_parts(par, &mut work, |(first, m)| {
        for (k, v) in m.iter_mut().enumerate() {
            let i = *first + k;
            let h =
                splitmix64(seed.wrapping_add((i as u64 >> 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
            let u = if i & 1 == 0 { h & 0xFFFF_FFFF } else { h >> 32 };
            *v = if u < below { 0.0 } else { keep };
        }
    });
    Ok(())
}

/// SplitMix64's output function (Steele, Lea, Flood 2014).
fn splitmix64(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Fewer rows than this in a part are not worth a worker.
const ROWS_PER_PART: usize = 32;

/// The constants of one Adam step `t`.
#[derive(Debug, Clone, Copy)]
pub struct AdamStep {
    /// lr / (1 − β1ᵗ).
    pub step_size: f32,
    /// 1 − β1.
    pub w1: f32,
    /// 1 − β2.
    pub w2: f32,
    /// 1/√(1 − β2ᵗ).
    pub inv_sqrt_bc2: f32,
    /// ε.
    pub eps: f32,
}

impl AdamStep {
    /// The constants for step `t` (1-based) of Adam(lr, β1, β2, ε).
    pub fn new(lr: f64, b1: f64, b2: f64, eps: f64, t: i64) -> Self {
        let bc1 = 1.0 - b1.powi(t as i32);
        let bc2 = 1.0 - b2.powi(t as i32);
        Self {
            step_size: (lr / bc1) as f32,
            w1: (1.0 - b1) as f32,
            w2: (1.0 - b2) as f32,
            inv_sqrt_bc2: (1.0 / bc2.sqrt()) as f32,
            eps: eps as f32,
        }
    }
}

/// One Adam step in place, element by element (PyTorch's single-tensor
/// Adam): `m ← m + (1−β1)(g − m)`, `v ← v + (1−β2)(g² − v)`,
/// `p ← p − step_size·m / (√v/√(1−β2ᵗ) + ε)`.
pub fn adam_step(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: AdamStep,
    par: &dyn Parallel,
) -> Result<(), ShapeError> {
    let n = p.len();
    check("gradient", g.len(), n)?;
    check("first moment", m.len(), n)?;
    check("second moment", v.len(), n)?;
    // Parts of whole blocks: below one block a part is not worth a worker.
    const BLOCK: usize = 1 << 14;
    let parts: Vec<(usize, usize)> = split(n.div_ceil(BLOCK), par.threads(), 1)
        .into_iter()
        .map(|(b, k)| {
            let start = (b * BLOCK).min(n);
            (start, ((b + k) * BLOCK).min(n) - start)
        })
        .collect();
    let ps = chunks_mut(p, &parts, 1);
    let ms = chunks_mut(m, &parts, 1);
    let vs = chunks_mut(v, &parts, 1);
    let mut work: Vec<_> = parts
        .iter()
        .zip(ps)
        .zip(ms)
        .zip(vs)
        .map(|(((&(first, count), p), m), v)| (&g[first..first + count], p, m, v))
        .collect();
    run_parts(par, &mut work, |(g, p, m, v)| adam_rows(p, g, m, v, c));
    Ok(())
}

#[inline(always)]
fn adam_rows_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: AdamStep) {
    let n = p.len().min(g.len()).min(m.len()).min(v.len());
    for i in 0..n {
        let gi = g[i];
        let mi = m[i] + c.w1 * (gi - m[i]);
        let vi = v[i] + c.w2 * (gi * gi - v[i]);
        m[i] = mi;
        v[i] = vi;
        p[i] -= c.step_size * mi / (vi.sqrt() * c.inv_sqrt_bc2 + c.eps);
    }
}

/// Splits `rows` into at most `threads` contiguous `(first, count)` parts
/// of at least `min` rows each (one part when there are fewer).
fn split(rows: usize, threads: usize, min: usize) -> Vec<(usize, usize)> {
    let t = threads.clamp(1, (rows / min.max(1)).max(1));
    let base = rows / t;
    let extra = rows % t;
    let mut out = Vec::with_capacity(t);
    let mut first = 0;
    for i in 0..t {
        let count = base + usize::from(i < extra);
        out.push((first, count));
        first += count;
    }
    out
}

/// Disjoint mutable pieces of `x` for `parts` of rows `width` wide.
fn chunks_mut<'a>(
    mut x: &'a mut [f32],
    parts: &[(usize, usize)],
    width: usize,
) -> Vec<&'a mut [f32]> {
    let mut out = Vec::with_capacity(parts.len());
    for &(_, count) in parts {
        let (head, tail) = x.split_at_mut(count * width);
        out.push(head);
        x = tail;
    }
    out
}

fn add(dst: &mut [f32], src: &[f32]) {
    for (d, s) in dst.iter_mut().zip(src) {
        *d += s;
    }
}

enum OutPart<'a> {
    /// This part's rows of `a`, and the whole mask (indexed by global row).
    Act(&'a mut [f32], Option<&'a [f32]>),
    Head(Head<'a>, &'a mut [f32]),
}

/// One thread's parameter-gradient sums.
struct Partial {
    gain: Vec<f32>,
    bias: Vec<f32>,
    lin_bias: Vec<f32>,
    head_w: Vec<f32>,
    head_b: Vec<f32>,
    on: bool,
}

impl Partial {
    fn new(shape: Shape, on: bool) -> Self {
        let n = if on { shape.heads * shape.width } else { 0 };
        Self {
            gain: vec![0.0; n],
            bias: vec![0.0; n],
            lin_bias: vec![0.0; n],
            head_w: vec![0.0; n],
            head_b: vec![0.0; if on { shape.heads } else { 0 }],
            on,
        }
    }
}

/// Defines `$name(args)`: `$body(args)` compiled for AVX2 + FMA when the CPU
/// has them (checked at run time), the baseline build of it otherwise.
macro_rules! dispatch {
    (fn $name:ident => $body:ident($($arg:ident: $ty:ty),* $(,)?)) => {
        #[allow(clippy::too_many_arguments)]
        fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn avx2($($arg: $ty),*) {
                    $body($($arg),*)
                }
                if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                    // SAFETY: the CPU has AVX2 and FMA (checked just above).
                    unsafe { avx2($($arg),*) };
                    return;
                }
            }
            $body($($arg),*)
        }
    };
}

dispatch!(fn forward_rows => forward_rows_body(
    shape: Shape,
    first: usize,
    z: &mut [f32],
    lin_bias: Option<&[f32]>,
    affine: Affine<'_>,
    eps: f32,
    rstd: &mut [f32],
    out: &mut OutPart<'_>,
));

dispatch!(fn backward_rows => backward_rows_body(
    shape: Shape,
    first: usize,
    norm: &[f32],
    rstd: &[f32],
    affine: Affine<'_>,
    up: Upstream<'_>,
    dz: &mut [f32],
    acc: &mut Partial,
));

dispatch!(fn adam_rows => adam_rows_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: AdamStep));

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_rows_body(
    shape: Shape,
    first: usize,
    z: &mut [f32],
    lin_bias: Option<&[f32]>,
    affine: Affine<'_>,
    eps: f32,
    rstd: &mut [f32],
    out: &mut OutPart<'_>,
) {
    let h = shape.width;
    let inv_h = 1.0 / h as f32;
    for (i, (row, rs)) in z.chunks_exact_mut(h).zip(rstd.iter_mut()).enumerate() {
        let r = first + i;
        let e = r / shape.rows;
        let g = &affine.gain[e * h..(e + 1) * h];
        let b = &affine.bias[e * h..(e + 1) * h];
        if let Some(lb) = lin_bias {
            for (v, &lb) in row.iter_mut().zip(&lb[e * h..(e + 1) * h]) {
                *v += lb;
            }
        }
        let mean = sum(row) * inv_h;
        let var = sum_sq_dev(row, mean) * inv_h;
        let s = 1.0 / (var + eps).sqrt();
        *rs = s;
        for v in row.iter_mut() {
            *v = (*v - mean) * s;
        }
        match out {
            OutPart::Act(a, mask) => {
                let a = &mut a[i * h..(i + 1) * h];
                for ((a, &n), (&g, &b)) in a.iter_mut().zip(&*row).zip(g.iter().zip(b)) {
                    *a = relu(n * g + b);
                }
                if let Some(m) = mask {
                    for (a, &m) in a.iter_mut().zip(&m[r * h..(r + 1) * h]) {
                        *a *= m;
                    }
                }
            }
            OutPart::Head(hd, q) => {
                let w = &hd.w[e * h..(e + 1) * h];
                q[i] = relu_dot(row, g, b, w) + hd.b[e];
            }
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_rows_body(
    shape: Shape,
    first: usize,
    norm: &[f32],
    rstd: &[f32],
    affine: Affine<'_>,
    up: Upstream<'_>,
    dz: &mut [f32],
    acc: &mut Partial,
) {
    let h = shape.width;
    let inv_h = 1.0 / h as f32;
    for (i, d) in dz.chunks_exact_mut(h).enumerate() {
        let r = first + i;
        let e = r / shape.rows;
        let ps = e * h..(e + 1) * h;
        let n = &norm[r * h..(r + 1) * h];
        let g = &affine.gain[ps.clone()];
        let b = &affine.bias[ps.clone()];
        // d ← ∂L/∂y (y = n̂·g + β), through the ReLU.
        let y = |n: f32, g: f32, b: f32| n * g + b;
        match up {
            Upstream::Act(da) => {
                let da = &da[r * h..(r + 1) * h];
                for ((d, &da), ((&n, &g), &b)) in d.iter_mut().zip(da).zip(n.iter().zip(g).zip(b)) {
                    *d = if y(n, g, b) > 0.0 { da } else { 0.0 };
                }
            }
            Upstream::Dropped(da, m) => {
                let (da, m) = (&da[r * h..(r + 1) * h], &m[r * h..(r + 1) * h]);
                for ((d, (&da, &m)), ((&n, &g), &b)) in d
                    .iter_mut()
                    .zip(da.iter().zip(m))
                    .zip(n.iter().zip(g).zip(b))
                {
                    *d = if y(n, g, b) > 0.0 { da * m } else { 0.0 };
                }
            }
            Upstream::Head(hd, dq) => {
                let w = &hd.w[ps.clone()];
                let dqr = dq[r];
                for ((d, &w), ((&n, &g), &b)) in d.iter_mut().zip(w).zip(n.iter().zip(g).zip(b)) {
                    *d = if y(n, g, b) > 0.0 { dqr * w } else { 0.0 };
                }
                if acc.on {
                    let gw = &mut acc.head_w[ps.clone()];
                    for (gw, ((&n, &g), &b)) in gw.iter_mut().zip(n.iter().zip(g).zip(b)) {
                        *gw += relu(y(n, g, b)) * dqr;
                    }
                    acc.head_b[e] += dqr;
                }
            }
        }
        if acc.on {
            let gg = &mut acc.gain[ps.clone()];
            let gb = &mut acc.bias[ps.clone()];
            for ((gg, gb), (&d, &n)) in gg.iter_mut().zip(gb.iter_mut()).zip(d.iter().zip(n)) {
                *gg += d * n;
                *gb += d;
            }
        }
        // d ← ∂L/∂n̂, then the LayerNorm backward:
        // ∂z = (1/σ)·(∂n̂ − mean ∂n̂ − n̂·mean(∂n̂·n̂)).
        for (d, &g) in d.iter_mut().zip(g) {
            *d *= g;
        }
        let c1 = sum(d) * inv_h;
        let c2 = dot(d, n) * inv_h;
        let s = rstd[r];
        for (d, &n) in d.iter_mut().zip(n) {
            *d = s * (*d - c1 - n * c2);
        }
        if acc.on {
            for (lb, &d) in acc.lin_bias[ps].iter_mut().zip(&*d) {
                *lb += d;
            }
        }
    }
}

/// ReLU that keeps NaN (as torch's does), so a diverged net stays visible.
#[inline(always)]
fn relu(y: f32) -> f32 {
    if y < 0.0 { 0.0 } else { y }
}

// Reductions in eight lanes, so that they vectorise without reassociating
// one running sum.
const LANES: usize = 8;

#[inline(always)]
fn sum(x: &[f32]) -> f32 {
    let (c, tail) = x.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for ch in c {
        for l in 0..LANES {
            acc[l] += ch[l];
        }
    }
    acc.iter().sum::<f32>() + tail.iter().sum::<f32>()
}

#[inline(always)]
fn sum_sq_dev(x: &[f32], mean: f32) -> f32 {
    let (c, tail) = x.as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for ch in c {
        for l in 0..LANES {
            let d = ch[l] - mean;
            acc[l] += d * d;
        }
    }
    acc.iter().sum::<f32>() + tail.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>()
}

#[inline(always)]
fn dot(x: &[f32], y: &[f32]) -> f32 {
    let k = x.len().min(y.len());
    let (cx, tx) = x[..k].as_chunks::<LANES>();
    let (cy, ty) = y[..k].as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for (a, b) in cx.iter().zip(cy) {
        for l in 0..LANES {
            acc[l] += a[l] * b[l];
        }
    }
    acc.iter().sum::<f32>() + tx.iter().zip(ty).map(|(a, b)| a * b).sum::<f32>()
}

/// Σ_j relu(n_j·g_j + b_j)·w_j.
#[inline(always)]
fn relu_dot(n: &[f32], g: &[f32], b: &[f32], w: &[f32]) -> f32 {
    let k = n.len().min(g.len()).min(b.len()).min(w.len());
    let (cn, tn) = n[..k].as_chunks::<LANES>();
    let (cg, tg) = g[..k].as_chunks::<LANES>();
    let (cb, tb) = b[..k].as_chunks::<LANES>();
    let (cw, tw) = w[..k].as_chunks::<LANES>();
    let mut acc = [0.0f32; LANES];
    for ((n, g), (b, w)) in cn.iter().zip(cg).zip(cb.iter().zip(cw)) {
        for l in 0..LANES {
            acc[l] += relu(n[l] * g[l] + b[l]) * w[l];
        }
    }
    let tail: f32 = tn
        .iter()
        .zip(tg)
        .zip(tb.iter().zip(tw))
        .map(|((&n, &g), (&b, &w))| relu(n * g + b) * w)
        .sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    //! Checked against a plain per-element f64 reference of the same maths.
    use super::*;
    use rand::{Rng, SeedableRng, rngs::StdRng};

    /// [`ln_relu_forward`] with ε 1e-5; returns 1/σ of the rows.
    fn fwd(
        s: Shape,
        z: &mut [f32],
        lb: Option<&[f32]>,
        aff: Affine<'_>,
        out: Out<'_>,
        par: &dyn Parallel,
    ) -> Vec<f32> {
        let mut rstd = vec![0.0; s.total_rows()];
        ln_relu_forward(s, z, lb, aff, 1e-5, &mut rstd, out, par).unwrap();
        rstd
    }

    fn rand_vec(rng: &mut StdRng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    }

    struct RefOut {
        norm: Vec<f64>,
        rstd: Vec<f64>,
        act: Vec<f64>,
        q: Vec<f64>,
    }

    fn reference_forward(
        s: Shape,
        z: &[f32],
        g: &[f32],
        b: &[f32],
        w: &[f32],
        hb: &[f32],
        eps: f64,
    ) -> RefOut {
        let h = s.width;
        let mut o = RefOut {
            norm: vec![],
            rstd: vec![],
            act: vec![],
            q: vec![],
        };
        for r in 0..s.total_rows() {
            let e = r / s.rows;
            let row: Vec<f64> = z[r * h..(r + 1) * h].iter().map(|&v| v as f64).collect();
            let mean = row.iter().sum::<f64>() / h as f64;
            let var = row.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / h as f64;
            let rs = 1.0 / (var + eps).sqrt();
            o.rstd.push(rs);
            let mut q = hb[e] as f64;
            for j in 0..h {
                let n = (row[j] - mean) * rs;
                o.norm.push(n);
                let a = (n * g[e * h + j] as f64 + b[e * h + j] as f64).max(0.0);
                o.act.push(a);
                q += a * w[e * h + j] as f64;
            }
            o.q.push(q);
        }
        o
    }

    fn close(a: &[f32], b: &[f64], tol: f64, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            let err = (*x as f64 - y).abs();
            assert!(
                err <= tol * (1.0 + y.abs()),
                "{what}[{i}]: {x} vs {y} (err {err})"
            );
        }
    }

    /// z, g, β, the head's w and b.
    type Case = (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>);

    fn setup(seed: u64, s: Shape) -> Case {
        let mut rng = StdRng::seed_from_u64(seed);
        let z = rand_vec(&mut rng, s.len(), -2.0, 3.0);
        let g = rand_vec(&mut rng, s.heads * s.width, 0.5, 1.5);
        let b = rand_vec(&mut rng, s.heads * s.width, -0.5, 0.5);
        let w = rand_vec(&mut rng, s.heads * s.width, -1.0, 1.0);
        let hb = rand_vec(&mut rng, s.heads, -1.0, 1.0);
        (z, g, b, w, hb)
    }

    #[test]
    fn forward_matches_the_reference_with_any_thread_count_and_odd_widths() {
        for (s, threads) in [
            (
                Shape {
                    heads: 3,
                    rows: 70,
                    width: 37,
                },
                1,
            ),
            (
                Shape {
                    heads: 3,
                    rows: 70,
                    width: 37,
                },
                3,
            ),
            (
                Shape {
                    heads: 2,
                    rows: 256,
                    width: 256,
                },
                2,
            ),
        ] {
            let (z, g, b, w, hb) = setup(1, s);
            let want = reference_forward(s, &z, &g, &b, &w, &hb, 1e-5);
            let aff = Affine { gain: &g, bias: &b };
            let mut zn = z.clone();
            let mut rstd = vec![0.0; s.total_rows()];
            let mut act = vec![0.0; s.len()];
            rstd = fwd(s, &mut zn, None, aff, Out::Act(&mut act), &Scoped(threads));
            close(&zn, &want.norm, 1e-5, "norm");
            close(&rstd, &want.rstd, 1e-5, "rstd");
            close(&act, &want.act, 1e-5, "act");
            let mut zn = z.clone();
            let mut q = vec![0.0; s.total_rows()];
            let hd = Head { w: &w, b: &hb };
            fwd(
                s,
                &mut zn,
                None,
                aff,
                Out::Head(hd, &mut q),
                &Scoped(threads),
            );
            close(&q, &want.q, 1e-4, "q");
        }
    }

    /// The linear layer's bias added in the kernel is the bias added before.
    #[test]
    fn forward_adds_the_linear_bias_itself() {
        let s = Shape {
            heads: 3,
            rows: 50,
            width: 40,
        };
        let (z, g, b, _, _) = setup(8, s);
        let lb: Vec<f32> = (0..s.heads * s.width)
            .map(|i| (i as f32 * 0.3).sin())
            .collect();
        let with: Vec<f32> = z
            .iter()
            .enumerate()
            .map(|(k, v)| v + lb[(k / s.width / s.rows) * s.width + k % s.width])
            .collect();
        let aff = Affine { gain: &g, bias: &b };
        let (mut z1, mut z2) = (with, z.clone());
        let mut rstd = vec![0.0; s.total_rows()];
        let (mut a1, mut a2) = (vec![0.0; s.len()], vec![0.0; s.len()]);
        fwd(s, &mut z1, None, aff, Out::Act(&mut a1), &Serial);
        rstd = fwd(s, &mut z2, Some(&lb), aff, Out::Act(&mut a2), &Scoped(2));
        for (x, y) in a1.iter().zip(&a2) {
            assert!((x - y).abs() < 1e-5);
        }
        let e = ln_relu_forward(
            s,
            &mut z2,
            Some(&lb[1..]),
            aff,
            1e-5,
            &mut rstd,
            Out::Act(&mut a2),
            &Serial,
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("linear bias has 119 elements, expected 120"),
            "{e}"
        );
    }

    /// The loss L = Σ q·c (c fixed random) through the head, differentiated
    /// by central differences in f64 of the reference forward.
    #[test]
    fn backward_matches_finite_differences_of_the_reference() {
        let s = Shape {
            heads: 2,
            rows: 5,
            width: 12,
        };
        let (z, g, b, w, hb) = setup(2, s);
        let mut rng = StdRng::seed_from_u64(3);
        let c = rand_vec(&mut rng, s.total_rows(), -1.0, 1.0);
        let loss = |z: &[f32], g: &[f32], b: &[f32], w: &[f32], hb: &[f32]| -> f64 {
            let o = reference_forward(s, z, g, b, w, hb, 1e-5);
            o.q.iter().zip(&c).map(|(q, c)| q * *c as f64).sum()
        };
        // f64 differences of an f32-stored input: perturb by a step the
        // f32 can represent.
        let fd = |v: &[f32], i: usize, f: &dyn Fn(&[f32]) -> f64| {
            let hstep = 1e-2f32;
            let mut p = v.to_vec();
            p[i] = v[i] + hstep;
            let up = f(&p);
            p[i] = v[i] - hstep;
            let down = f(&p);
            (up - down) / (2.0 * hstep as f64)
        };
        let aff = Affine { gain: &g, bias: &b };
        let hd = Head { w: &w, b: &hb };
        for threads in [1, 2] {
            let mut norm = z.clone();
            let mut rstd = vec![0.0; s.total_rows()];
            let mut q = vec![0.0; s.total_rows()];
            rstd = fwd(
                s,
                &mut norm,
                None,
                aff,
                Out::Head(hd, &mut q),
                &Scoped(threads),
            );
            let mut dz = vec![0.0; s.len()];
            let n = s.heads * s.width;
            let (mut gg, mut gb, mut glb, mut gw, mut ghb) = (
                vec![0.0; n],
                vec![0.0; n],
                vec![0.0; n],
                vec![0.0; n],
                vec![0.0; s.heads],
            );
            let grads = Grads {
                gain: &mut gg,
                bias: &mut gb,
                lin_bias: &mut glb,
                head: Some((&mut gw, &mut ghb)),
            };
            ln_relu_backward(
                s,
                &norm,
                &rstd,
                aff,
                Upstream::Head(hd, &c),
                &mut dz,
                Some(grads),
                &Scoped(threads),
            )
            .unwrap();
            let tol = 2e-3;
            for i in 0..s.len() {
                let want = fd(&z, i, &|p| loss(p, &g, &b, &w, &hb));
                assert!(
                    (dz[i] as f64 - want).abs() < tol,
                    "dz[{i}] {} vs {want}",
                    dz[i]
                );
            }
            for i in 0..n {
                let want = fd(&g, i, &|p| loss(&z, p, &b, &w, &hb));
                assert!(
                    (gg[i] as f64 - want).abs() < tol,
                    "dg[{i}] {} vs {want}",
                    gg[i]
                );
                let want = fd(&b, i, &|p| loss(&z, &g, p, &w, &hb));
                assert!(
                    (gb[i] as f64 - want).abs() < tol,
                    "dβ[{i}] {} vs {want}",
                    gb[i]
                );
                let want = fd(&w, i, &|p| loss(&z, &g, &b, p, &hb));
                assert!(
                    (gw[i] as f64 - want).abs() < tol,
                    "dw[{i}] {} vs {want}",
                    gw[i]
                );
            }
            for e in 0..s.heads {
                let want = fd(&hb, e, &|p| loss(&z, &g, &b, &w, p));
                assert!(
                    (ghb[e] as f64 - want).abs() < tol,
                    "dhb[{e}] {} vs {want}",
                    ghb[e]
                );
                // The linear bias's gradient is the per-head sum of dz.
                for j in 0..s.width {
                    let col: f32 = (0..s.rows)
                        .map(|r| dz[(e * s.rows + r) * s.width + j])
                        .sum();
                    assert!((glb[e * s.width + j] - col).abs() < 1e-5);
                }
            }
        }
    }

    /// An `Upstream::Act` gradient equal to c·w gives what the head path gives.
    #[test]
    fn backward_from_activations_equals_backward_from_the_head() {
        let s = Shape {
            heads: 3,
            rows: 80,
            width: 24,
        };
        let (z, g, b, w, hb) = setup(4, s);
        let aff = Affine { gain: &g, bias: &b };
        let hd = Head { w: &w, b: &hb };
        let mut norm = z.clone();
        let mut rstd = vec![0.0; s.total_rows()];
        let mut act = vec![0.0; s.len()];
        rstd = fwd(s, &mut norm, None, aff, Out::Act(&mut act), &Scoped(2));
        let dq: Vec<f32> = (0..s.total_rows())
            .map(|i| (i as f32 * 0.37).sin())
            .collect();
        let da: Vec<f32> = (0..s.len())
            .map(|k| dq[k / s.width] * w[(k / s.width / s.rows) * s.width + k % s.width])
            .collect();
        let mut dz1 = vec![0.0; s.len()];
        let mut dz2 = vec![0.0; s.len()];
        ln_relu_backward(
            s,
            &norm,
            &rstd,
            aff,
            Upstream::Act(&da),
            &mut dz1,
            None,
            &Scoped(2),
        )
        .unwrap();
        ln_relu_backward(
            s,
            &norm,
            &rstd,
            aff,
            Upstream::Head(hd, &dq),
            &mut dz2,
            None,
            &Serial,
        )
        .unwrap();
        for (a, b) in dz1.iter().zip(&dz2) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    /// Two Adam steps against the formula in f64, split over workers and
    /// not, with a length that is not a multiple of the part size.
    #[test]
    fn adam_step_matches_the_formula_in_f64() {
        let n = (1 << 14) * 3 + 77;
        let mut rng = StdRng::seed_from_u64(5);
        let p0 = rand_vec(&mut rng, n, -1.0, 1.0);
        let gs = [
            rand_vec(&mut rng, n, -2.0, 2.0),
            rand_vec(&mut rng, n, -2.0, 2.0),
        ];
        let (lr, b1, b2, eps) = (1e-3, 0.9, 0.999, 1e-8);
        let mut want: Vec<(f64, f64, f64)> = p0.iter().map(|&p| (p as f64, 0.0, 0.0)).collect();
        for (t, g) in gs.iter().enumerate() {
            let t = t as i32 + 1;
            for (w, &gi) in want.iter_mut().zip(g) {
                let gi = gi as f64;
                w.1 = b1 * w.1 + (1.0 - b1) * gi;
                w.2 = b2 * w.2 + (1.0 - b2) * gi * gi;
                let mhat = w.1 / (1.0 - b1.powi(t));
                let vhat = w.2 / (1.0 - b2.powi(t));
                w.0 -= lr * mhat / (vhat.sqrt() + eps);
            }
        }
        for par in [&Serial as &dyn Parallel, &Scoped(2), &Scoped(5)] {
            let (mut p, mut m, mut v) = (p0.clone(), vec![0.0; n], vec![0.0; n]);
            for (t, g) in gs.iter().enumerate() {
                let c = AdamStep::new(lr, b1, b2, eps, t as i64 + 1);
                adam_step(&mut p, g, &mut m, &mut v, c, par).unwrap();
            }
            for (i, (x, w)) in p.iter().zip(&want).enumerate() {
                assert!((*x as f64 - w.0).abs() < 1e-6, "p[{i}] {x} vs {}", w.0);
                assert!((m[i] as f64 - w.1).abs() < 1e-6, "m[{i}]");
                assert!((v[i] as f64 - w.2).abs() < 1e-6, "v[{i}]");
            }
        }
        let c = AdamStep::new(lr, b1, b2, eps, 1);
        let e = adam_step(
            &mut [0.0; 4],
            &[0.0; 3],
            &mut [0.0; 4],
            &mut [0.0; 4],
            c,
            &Serial,
        )
        .unwrap_err();
        assert!(
            e.to_string()
                .contains("gradient has 3 elements, expected 4"),
            "{e}"
        );
    }

    /// Values 0 or 1/(1−p), the dropped share within 4σ of p, one mask for
    /// any split, another for another seed; p outside [0, 1) is refused.
    #[test]
    fn dropout_mask_is_bernoulli_and_split_independent() {
        let n = (1 << 14) * 5 + 3;
        for p in [0.1f32, 0.5, 0.9] {
            let mut a = vec![0.0; n];
            dropout_mask(&mut a, p, 42, &Serial).unwrap();
            let keep = 1.0 / (1.0 - p);
            assert!(a.iter().all(|&v| v == 0.0 || v == keep));
            let dropped = a.iter().filter(|&&v| v == 0.0).count() as f64 / n as f64;
            let sd = (p as f64 * (1.0 - p as f64) / n as f64).sqrt();
            assert!(
                (dropped - p as f64).abs() < 4.0 * sd,
                "p {p}: dropped {dropped}"
            );
            // Neighbours (the two halves of one hash) are not correlated.
            let both = a
                .chunks_exact(2)
                .filter(|c| c[0] == 0.0 && c[1] == 0.0)
                .count() as f64;
            let pairs = (n / 2) as f64;
            let want = pairs * (p as f64).powi(2);
            assert!(
                (both - want).abs() < 4.0 * want.sqrt() + 1.0,
                "p {p}: {both} vs {want}"
            );
            for par in [&Scoped(2) as &dyn Parallel, &Scoped(3)] {
                let mut b = vec![0.0; n];
                dropout_mask(&mut b, p, 42, par).unwrap();
                assert_eq!(a, b);
            }
            let mut c = vec![0.0; n];
            dropout_mask(&mut c, p, 43, &Serial).unwrap();
            assert_ne!(a, c);
        }
        let e = dropout_mask(&mut [0.0; 4], 1.0, 1, &Serial).unwrap_err();
        assert!(
            e.to_string().contains("dropout probability 1 is outside"),
            "{e}"
        );
    }

    /// Dropout inside the kernel: forward `a·mask`, and the backward from
    /// ∂L/∂(a·mask) equals the plain backward from ∂L/∂(a·mask)·mask.
    #[test]
    fn dropped_activations_and_their_backward() {
        let s = Shape {
            heads: 1,
            rows: 90,
            width: 40,
        };
        let (z, g, b, _, _) = setup(6, s);
        let aff = Affine { gain: &g, bias: &b };
        let mut mask = vec![0.0; s.len()];
        dropout_mask(&mut mask, 0.5, 9, &Serial).unwrap();
        let (mut n1, mut n2) = (z.clone(), z.clone());
        let mut rstd = vec![0.0; s.total_rows()];
        let (mut a1, mut a2) = (vec![0.0; s.len()], vec![0.0; s.len()]);
        fwd(s, &mut n1, None, aff, Out::Act(&mut a1), &Serial);
        rstd = fwd(
            s,
            &mut n2,
            None,
            aff,
            Out::Dropped(&mut a2, &mask),
            &Scoped(2),
        );
        for k in 0..s.len() {
            assert_eq!(a2[k], a1[k] * mask[k]);
        }
        let da: Vec<f32> = (0..s.len()).map(|k| (k as f32 * 0.11).cos()).collect();
        let masked: Vec<f32> = da.iter().zip(&mask).map(|(d, m)| d * m).collect();
        let (mut d1, mut d2) = (vec![0.0; s.len()], vec![0.0; s.len()]);
        ln_relu_backward(
            s,
            &n1,
            &rstd,
            aff,
            Upstream::Act(&masked),
            &mut d1,
            None,
            &Serial,
        )
        .unwrap();
        ln_relu_backward(
            s,
            &n1,
            &rstd,
            aff,
            Upstream::Dropped(&da, &mask),
            &mut d2,
            None,
            &Scoped(2),
        )
        .unwrap();
        for (x, y) in d1.iter().zip(&d2) {
            assert!((x - y).abs() < 1e-6);
        }
    }

    #[test]
    fn mismatched_shapes_are_named_and_relu_keeps_nan() {
        let s = Shape {
            heads: 2,
            rows: 4,
            width: 8,
        };
        let g = vec![1.0; 16];
        let aff = Affine { gain: &g, bias: &g };
        let mut z = vec![0.0; 63];
        let mut rstd = vec![0.0; 8];
        let mut act = vec![0.0; 64];
        let e = ln_relu_forward(
            s,
            &mut z,
            None,
            aff,
            1e-5,
            &mut rstd,
            Out::Act(&mut act),
            &Serial,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("z has 63 elements, expected 64"),
            "{e}"
        );
        let mut dz = vec![0.0; 64];
        let dq = vec![0.0; 8];
        let hd = Head { w: &g, b: &g[..2] };
        let (mut a, mut b, mut c) = (vec![0.0; 16], vec![0.0; 16], vec![0.0; 16]);
        let grads = Grads {
            gain: &mut a,
            bias: &mut b,
            lin_bias: &mut c,
            head: None,
        };
        let e = ln_relu_backward(
            s,
            &act,
            &rstd,
            aff,
            Upstream::Head(hd, &dq),
            &mut dz,
            Some(grads),
            &Serial,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("head upstream needs head gradients"),
            "{e}"
        );
        assert!(relu(f32::NAN).is_nan());
        assert_eq!(relu(-1.0), 0.0);
    }
}
