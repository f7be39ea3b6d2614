//! Temporary profiling of the Diffusion Policy parts (removed before hand-off).
use burn::tensor::{Device, Tensor, TensorData};
use reset_diffusion::SplitMix64;
use reset_models::diffusion_policy::DiffusionPolicyConfig;
use reset_nn::Init;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut c = DiffusionPolicyConfig::cpu();
    let get = |k: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1).cloned())
    };
    if let Some(s) = get("--ch") {
        c.cnn_channels = s.parse().unwrap();
    }
    if let Some(s) = get("--img") {
        c.image_size = s.parse().unwrap();
    }
    if let Some(s) = get("--crop") {
        c.crop_size = s.parse().unwrap();
    }
    if let Some(s) = get("--un") {
        c.pixel_unshuffle = s.parse().unwrap();
    }
    if let Some(s) = get("--dims") {
        c.down_dims = s.split(',').map(|x| x.parse().unwrap()).collect();
    }
    if let Some(s) = get("--kp") {
        c.keypoints = s.parse().unwrap();
    }
    if let Some(s) = get("--k") {
        c.kernel_size = s.parse().unwrap();
    }
    if let Some(s) = get("--sed") {
        c.step_embed_dim = s.parse().unwrap();
    }
    if let Some(s) = get("--strides") {
        c.cnn_strides = s.split(',').map(|x| x.parse().unwrap()).collect();
    }
    let b: usize = get("--b").map(|s| s.parse().unwrap()).unwrap_or(64);
    let dev = Device::flex().autodiff();
    let mut m = c.init(&mut Init::new(&dev, 0));
    let process = c.process().unwrap();
    let mut optim = reset_nn::train::adamw(0.0);
    let (to, cr) = (c.obs_horizon, c.crop_size);
    let mut rng = SplitMix64::new(0);
    let mut ema = reset_nn::train::Ema::new(&m);
    for i in 0..4 {
        let t = Instant::now();
        let img = Tensor::<5>::from_data(
            TensorData::new(vec![0.5f32; b * to * 3 * cr * cr], [b, to, 3, cr, cr]),
            &dev,
        );
        let st = Tensor::<3>::zeros([b, to, 5], &dev);
        let acts = Tensor::<3>::zeros([b, c.pred_horizon, 5], &dev);
        let draw = process.draw(&mut rng, b, c.pred_horizon * 5);
        let cond = m.encode(img, st, None);
        let loss = m.loss(&process, cond, acts, &draw);
        m = reset_nn::train::train_step(m, &mut optim, loss, 1e-4, None, i)
            .unwrap()
            .0;
        let t1 = t.elapsed();
        ema.update(&m, 0.9);
        eprintln!("step {:?} (+ema {:?})", t1, t.elapsed() - t1);
    }
    let dev = Device::flex();
    let m = c.init(&mut Init::new(&dev, 0));
    let cond = Tensor::<2>::zeros([1, c.cond_dim()], &dev);
    let t = Instant::now();
    for _ in 0..20 {
        let x = Tensor::<3>::zeros([1, c.pred_horizon, 5], &dev);
        let y = m.unet.forward(x, &[5.0], cond.clone());
        let _: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
    }
    eprintln!("unet b=1 fwd {:?}", t.elapsed() / 20);
    let t = Instant::now();
    for _ in 0..20 {
        let im = Tensor::<5>::from_data(
            TensorData::new(vec![0.5f32; to * 3 * cr * cr], [1, to, 3, cr, cr]),
            &dev,
        );
        let y = m.encode(im, Tensor::<3>::zeros([1, to, 5], &dev), None);
        let _: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
    }
    eprintln!("enc b=1 fwd {:?}", t.elapsed() / 20);
}
