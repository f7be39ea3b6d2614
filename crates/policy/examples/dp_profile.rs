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
    if args.iter().any(|a| a == "--encprof") {
        let dev = Device::flex();
        let m = c.init(&mut Init::new(&dev, 0));
        let n = b * c.obs_horizon;
        let cr = c.crop_size;
        let f = 2;
        for _ in 0..3 {
            let x = Tensor::<4>::from_data(TensorData::new(vec![0.5f32; n * 3 * cr * cr], [n, 3, cr, cr]), &dev);
            let sync = |x: &Tensor<4>| { let _: f32 = x.clone().sum().into_scalar(); };
            let t = Instant::now();
            let x = x.mul_scalar(2.0).sub_scalar(1.0);
            sync(&x);
            eprint!("scale {:?} ", t.elapsed());
            let t = Instant::now();
            let mut x = x.reshape([n, 3, cr / f, f, cr / f, f]).permute([0, 1, 3, 5, 2, 4]).reshape([n, 12, cr / f, cr / f]);
            sync(&x);
            eprint!("unshuffle {:?} ", t.elapsed());
            for (conv, norm) in m.encoder.cnn.convs.iter().zip(&m.encoder.cnn.norms) {
                let t = Instant::now();
                x = conv.forward(x);
                sync(&x);
                eprint!("conv {:?} ", t.elapsed());
                let t = Instant::now();
                x = norm.forward(x);
                sync(&x);
                eprint!("gn {:?} ", t.elapsed());
                let t = Instant::now();
                x = burn::tensor::activation::relu(x);
                sync(&x);
                eprint!("relu {:?} ", t.elapsed());
            }
            let t = Instant::now();
            let h = m.encoder.cnn.head.forward(x);
            let k = reset_nn::blocks::spatial_softmax(h);
            let _: f32 = k.sum().into_scalar();
            eprintln!("head+ssm {:?}", t.elapsed());
        }
        return;
    }
    let dev = Device::flex().autodiff();
    let mut m = c.init(&mut Init::new(&dev, 0));
    let process = c.process().unwrap();
    let mut optim = reset_nn::train::adamw(0.0);
    let (to, cr) = (c.obs_horizon, c.crop_size);
    let mut rng = SplitMix64::new(0);
    let mut ema = reset_nn::train::Ema::new(&m);
    for i in 0..4 {
        let t = Instant::now();
        let [ci, hi, wi] = c.image_input_shape();
        let img = Tensor::<5>::from_data(
            TensorData::new(vec![0.5f32; b * to * ci * hi * wi], [b, to, ci, hi, wi]),
            &dev,
        );
        let st = Tensor::<3>::zeros([b, to, 5], &dev);
        let acts = Tensor::<3>::zeros([b, c.pred_horizon, 5], &dev);
        let draw = process.draw(&mut rng, b, c.pred_horizon * 5);
        let t_in = t.elapsed();
        let cond = m.encode(img, st, None);
        let _: f32 = cond.clone().sum().into_scalar();
        let t_enc = t.elapsed();
        let loss = m.loss(&process, cond, acts, &draw);
        let lv: f32 = loss.clone().into_scalar();
        let t_loss = t.elapsed();
        let grads = burn::optim::GradientsParams::from_grads(loss.backward(), &m);
        let t_bwd = t.elapsed();
        m = optim.step(1e-4, m, grads);
        let t2 = t.elapsed();
        eprintln!("  inputs {:?} enc {:?} unet+loss {:?} backward {:?} optim {:?} ({lv} {i})", t_in, t_enc - t_in, t_loss - t_enc, t_bwd - t_loss, t2 - t_bwd);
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
            TensorData::new(vec![0.5f32; to * 12 * (cr / 2) * (cr / 2)], [1, to, 12, cr / 2, cr / 2]),
            &dev,
        );
        let y = m.encode(im, Tensor::<3>::zeros([1, to, 5], &dev), None);
        let _: Vec<f32> = y.into_data().try_to_vec::<f32>().unwrap();
    }
    eprintln!("enc b=1 fwd {:?}", t.elapsed() / 20);
}
