//! Temporary: keypoint spread of a trained checkpoint over the demo frames (removed before hand-off).
use burn::tensor::{Device, Tensor, TensorData};
use reset_models::diffusion_policy::DiffusionPolicyConfig;
use reset_nn::Init;
fn main() {
    let a: Vec<String> = std::env::args().skip(1).collect();
    if a[0] == "picks" {
        let ds = reset_dataset::LeRobotDataset::open(std::path::Path::new("out/data/carrot_bowl/demos_id")).unwrap();
        for k in 0..ds.num_episodes() {
            let r = ds.episode(k).unwrap();
            let ac = r.get("action").unwrap().f32().unwrap();
            let t = (0..r.len()).find(|&t| ac[t * 5 + 3] > 0.5).unwrap();
            eprintln!("{k:2} pick ({:.3}, {:.3}, {:.2}) place ({:.3}, {:.3})", ac[t*5], ac[t*5+1], ac[t*5+2], ac[(r.len()-1)*5], ac[(r.len()-1)*5+1]);
        }
        return;
    }
    if a[0] == "show" {
        let ds = reset_dataset::LeRobotDataset::open(std::path::Path::new("out/data/carrot_bowl/demos_id")).unwrap();
        let k: usize = a[1].parse().unwrap();
        let r = ds.episode(k).unwrap();
        let st = r.get("observation.state").unwrap().f32().unwrap();
        let ac = r.get("action").unwrap().f32().unwrap();
        for t in 0..r.len() {
            eprintln!("{t:2} state {:?} action {:?}", &st[t*5..t*5+5].iter().map(|v| (v*1000.0).round()/1000.0).collect::<Vec<_>>(), &ac[t*5..t*5+5].iter().map(|v| (v*1000.0).round()/1000.0).collect::<Vec<_>>());
        }
        return;
    }
    let ck = std::path::PathBuf::from(&a[0]);
    let info = reset_nn::train::Checkpointer::read_state(&ck).unwrap();
    let c: DiffusionPolicyConfig = serde_json::from_value(info.config.clone()).unwrap();
    let dev = Device::flex();
    let mut m = c.init(&mut Init::new(&dev, 0));
    if a.len() < 2 {
        reset_nn::train::load_weights(&ck.join("ema.safetensors"), &mut m, Some(&info.config))
            .unwrap();
    }
    let ds =
        reset_dataset::LeRobotDataset::open(std::path::Path::new("out/data/carrot_bowl/demos_id"))
            .unwrap();
    let mut kps = Vec::new();
    let mut picks = Vec::new();
    for k in 0..20 {
        let r = ds.episode(k).unwrap();
        let ac = r.get("action").unwrap().f32().unwrap();
        let t = (0..r.len()).find(|&t| ac[t * 5 + 3] > 0.5).unwrap();
        picks.push((ac[t * 5], ac[t * 5 + 1]));
        let f = &ds.frames(k, "observation.images.top").unwrap()[0];
        let small = reset_policy::dp::resize_area(f, 224, 224, c.image_size).unwrap();
        let o = (c.image_size - c.crop_size) / 2;
        let mut v = Vec::new();
        reset_models::diffusion_policy::image_input(&mut v, &small, &c, (o, o));
        let [ci, hi, wi] = c.image_input_shape();
        let x = Tensor::<4>::from_data(TensorData::new(v, [1, ci, hi, wi]), &dev);
        let kp = m.encoder.cnn.forward(x).into_data().try_to_vec::<f32>().unwrap();
        kps.push(kp);
    }
    let corr = |a: &[f32], b: &[f32]| {
        let n = a.len() as f32;
        let (ma, mb) = (a.iter().sum::<f32>() / n, b.iter().sum::<f32>() / n);
        let cov: f32 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let va: f32 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let vb: f32 = b.iter().map(|y| (y - mb).powi(2)).sum();
        cov / (va * vb).sqrt().max(1e-12)
    };
    let px: Vec<f32> = picks.iter().map(|p| p.0).collect();
    let py: Vec<f32> = picks.iter().map(|p| p.1).collect();
    let nk = kps[0].len();
    let mut best = (0.0f32, 0.0f32);
    for j in 0..nk {
        let col: Vec<f32> = kps.iter().map(|k| k[j]).collect();
        if j % 2 == 0 { best.0 = best.0.max(corr(&col, &px).abs()); } else { best.1 = best.1.max(corr(&col, &py).abs()); }
    }
    eprintln!("max |corr| keypoint x ~ carrot x {:.3}, keypoint y ~ carrot y {:.3}", best.0, best.1);
    let n = kps[0].len();
    let mut sds = Vec::new();
    for j in 0..n {
        let mean = kps.iter().map(|k| k[j]).sum::<f32>() / 20.0;
        let sd = (kps.iter().map(|k| (k[j] - mean).powi(2)).sum::<f32>() / 20.0).sqrt();
        sds.push(sd);
    }
    sds.sort_by(|a, b| b.total_cmp(a));
    eprintln!(
        "keypoint coordinate std over 20 first frames (desc): {:?}",
        &sds.iter()
            .map(|v| (v * 1000.0).round() / 1000.0)
            .collect::<Vec<_>>()
    );
}
