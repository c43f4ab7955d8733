//! Profiles the pieces of one training step (batch 128 + 64 augmentation images).
//! `cargo run -p s2s-learner --example profile_step -- DATASET [THREADS [WIDTHS [coordconv] [recon=FRAC]]]`
//! e.g. `... ds1000 1 16,32,64,128 coordconv recon=0.25`.
use rand::{Rng, SeedableRng};
use s2s_learner::generator::augment;
use s2s_learner::generator::dataset::Dataset;
use s2s_learner::generator::model::{Generator, ModelConfig, images_f32_to_tensor};
use s2s_learner::generator::train::{Adam, loss};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn};

fn time<T>(what: &str, reps: usize, mut f: impl FnMut() -> T) -> f64 {
    let _ = f();
    let t = Instant::now();
    for _ in 0..reps {
        let _ = f();
    }
    let ms = t.elapsed().as_secs_f64() * 1000.0 / reps as f64;
    println!("{what:<48} {ms:9.1} ms");
    ms
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let ds = Dataset::load(std::path::Path::new(&args[1])).unwrap();
    let threads: i32 = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(1);
    tch::set_num_threads(threads);
    println!("threads {threads}");
    let style = ds.meta.style;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    time("64 paired_aug (3D deform, refit, 2 rasters)", 3, || {
        for _ in 0..64 {
            let i = rng.random_range(0..ds.len());
            let _ =
                augment::paired_aug(&ds.trajectory(i), &ds.calibration, &style, false, &mut rng);
        }
    });
    time("64 image_aug (affine + raster + noise)", 3, || {
        for _ in 0..64 {
            let i = rng.random_range(0..ds.len());
            let _ = augment::image_aug(&ds.polyline(i, 0), &style, false, &mut rng);
        }
    });
    let vs = nn::VarStore::new(Device::Cpu);
    let widths = args
        .get(3)
        .map(|s| s2s_learner::generator::model::parse_widths(s).unwrap())
        .unwrap_or(s2s_learner::generator::model::DEFAULT_WIDTHS);
    let coordconv = args.iter().any(|a| a == "coordconv");
    let recon_frac: f64 = args
        .iter()
        .find_map(|a| a.strip_prefix("recon="))
        .map(|s| s.parse().unwrap())
        .unwrap_or(1.0);
    println!("widths {widths:?} coordconv {coordconv} recon_frac {recon_frac}");
    let g = Generator::new(
        &vs,
        ModelConfig {
            widths,
            coordconv,
            ..Default::default()
        },
    );
    let mut adam = Adam::new(&vs, 1e-3);
    let a = Tensor::rand([128, 3, 64, 64], (Kind::Float, Device::Cpu));
    let b = Tensor::rand([128, 3, 64, 64], (Kind::Float, Device::Cpu));
    let e = Tensor::rand([64, 3, 64, 64], (Kind::Float, Device::Cpu));
    let gt = Tensor::rand([128, 100, 3], (Kind::Float, Device::Cpu));
    let v = vec![0.5f32; 128 * 64 * 64 * 3];
    time("hwc f32 -> tensor x4 (128 images)", 5, || {
        (0..4)
            .map(|_| images_f32_to_tensor(&v, 128))
            .collect::<Vec<_>>()
    });
    let x = Tensor::cat(&[&a, &b, &e], 0);
    time("encoder fwd (320 img)", 3, || {
        tch::no_grad(|| g.encoder.forward_t(&x, true))
    });
    time("encoder fwd+bwd (320 img)", 3, || {
        adam.zero_grad();
        let (mu, _) = g.encoder.forward_t(&x, true);
        mu.sum(Kind::Float).backward();
    });
    let z = Tensor::randn([320, 32], (Kind::Float, Device::Cpu));
    let dec = g.decoder.as_ref().unwrap();
    time("decoder fwd (320 img)", 3, || {
        tch::no_grad(|| dec.forward_t(&z, true))
    });
    time("decoder fwd+bwd (320 img)", 3, || {
        adam.zero_grad();
        dec.forward_t(&z, true).sum(Kind::Float).backward();
    });
    let zz = Tensor::randn([128, 64], (Kind::Float, Device::Cpu));
    time("mlp+spline fwd+bwd (128)", 5, || {
        adam.zero_grad();
        g.decode_traj(&zz).1.sum(Kind::Float).backward();
    });
    let tg = Tensor::cat(&[&a, &b, &e], 0);
    time("full fwd+loss+bwd (128 + 64 extra)", 3, || {
        adam.zero_grad();
        let f = g.forward_sub(&a, &b, Some(&e), true, (128.0 * recon_frac) as i64);
        let (l, _) = loss(
            &g,
            &f,
            Some(&tg),
            &gt,
            s2s_learner::generator::train::LossWeights::plain(1e-4),
        );
        l.backward();
    });
    time("full fwd+loss+bwd (128, no extra)", 3, || {
        adam.zero_grad();
        let f = g.forward_sub(&a, &b, None, true, (128.0 * recon_frac) as i64);
        let (l, _) = loss(
            &g,
            &f,
            Some(&Tensor::cat(&[&a, &b], 0)),
            &gt,
            s2s_learner::generator::train::LossWeights::plain(1e-4),
        );
        l.backward();
    });
    let xcl = x.permute([0, 2, 3, 1]).contiguous().permute([0, 3, 1, 2]);
    println!("cl strides {:?}", xcl.stride());
    time("encoder fwd+bwd (320 img, channels_last input)", 3, || {
        adam.zero_grad();
        let (mu, _) = g.encoder.forward_t(&xcl, true);
        mu.sum(Kind::Float).backward();
    });
    time("adam step (hand-written)", 5, || adam.step());
    println!(
        "params {}",
        vs.variables().values().map(|t| t.numel()).sum::<usize>()
    );
}
