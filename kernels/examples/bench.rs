//! Times the row kernels on the critic's E = 10 shapes (batch 256, width 256):
//! `cargo run -p s2s-kernels --example bench [threads]`. Prints ns per element.
use s2s_kernels::*;
use std::time::Instant;

fn main() {
    let threads: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1);
    let s = Shape {
        heads: 10,
        rows: 256,
        width: 256,
    };
    let n = s.len();
    let g = vec![1.1f32; s.heads * s.width];
    let b = vec![0.1f32; s.heads * s.width];
    let w = vec![0.01f32; s.heads * s.width];
    let hb = vec![0.0f32; s.heads];
    let z0: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0)
        .collect();
    let mut z = z0.clone();
    let mut rstd = vec![0.0; s.total_rows()];
    let mut a = vec![0.0; n];
    let mut q = vec![0.0; s.total_rows()];
    let mut dz = vec![0.0; n];
    let par = Scoped(threads);
    let aff = Affine { gain: &g, bias: &b };
    let reps = 200;
    let time = |f: &mut dyn FnMut()| {
        for _ in 0..10 {
            f();
        }
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        t.elapsed().as_secs_f64() / reps as f64
    };
    let t_fwd = time(&mut || {
        z.copy_from_slice(&z0);
        ln_relu_forward(
            s,
            &mut z,
            None,
            aff,
            1e-5,
            &mut rstd,
            Out::Act(&mut a),
            &par,
        )
        .unwrap();
    });
    let t_copy = time(&mut || z.copy_from_slice(&z0));
    let t_head = time(&mut || {
        z.copy_from_slice(&z0);
        ln_relu_forward(
            s,
            &mut z,
            None,
            aff,
            1e-5,
            &mut rstd,
            Out::Head(Head { w: &w, b: &hb }, &mut q),
            &par,
        )
        .unwrap();
    });
    let (mut gg, mut gb, mut gl) = (vec![0.0; 2560], vec![0.0; 2560], vec![0.0; 2560]);
    let t_bwd = time(&mut || {
        let grads = Grads {
            gain: &mut gg,
            bias: &mut gb,
            lin_bias: &mut gl,
            head: None,
        };
        ln_relu_backward(
            s,
            &z,
            &rstd,
            aff,
            Upstream::Act(&a),
            &mut dz,
            Some(grads),
            &par,
        )
        .unwrap();
    });
    let ns = |t: f64| t * 1e9 / n as f64;
    println!(
        "{threads} thread(s), {} x {}: forward {:.3} ms ({:.2} ns/elem, copy {:.3} ms incl.), forward+head {:.3} ms, backward+grads {:.3} ms ({:.2} ns/elem)",
        s.total_rows(),
        s.width,
        t_fwd * 1e3,
        ns(t_fwd - t_copy),
        t_copy * 1e3,
        t_head * 1e3,
        t_bwd * 1e3,
        ns(t_bwd)
    );
}
