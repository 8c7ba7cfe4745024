//! Where the encoder's time goes at the paper's size (N = 2562): each op timed alone.
//! Run: cargo run --release -p meshflow-nmf --example profile_encoder -- CHECKPOINT
use std::time::Instant;

use candle_core::{Device, Tensor};
use meshflow_nmf::NeuralMeshFlow;

fn median_ms(mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..9)
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).unwrap());
    t[4]
}

fn main() {
    let path = std::env::args().nth(1).expect("usage: profile_encoder CHECKPOINT");
    let model = NeuralMeshFlow::load(std::path::Path::new(&path)).unwrap();
    let dev = Device::Cpu;
    let n = 2562;
    let x = Tensor::randn(0f32, 1.0, (n, 3), &dev).unwrap();
    println!("encoder total: {:.1} ms", median_ms(|| { model.encode_tensor(&x).unwrap(); }));
    let a = Tensor::randn(0f32, 1.0, (n, 256), &dev).unwrap();
    let w = Tensor::randn(0f32, 1.0, (1000, 256), &dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, 1000, &dev).unwrap();
    let y = a.matmul(&w.t().unwrap()).unwrap();
    println!("matmul [2562,256]x[256,1000] (w.t()): {:.1} ms", median_ms(|| { a.matmul(&w.t().unwrap()).unwrap(); }));
    let wt = w.t().unwrap().contiguous().unwrap();
    println!("matmul contiguous rhs: {:.1} ms", median_ms(|| { a.matmul(&wt).unwrap(); }));
    println!("broadcast_add bias: {:.1} ms", median_ms(|| { y.broadcast_add(&b).unwrap(); }));
    println!("relu: {:.1} ms", median_ms(|| { y.relu().unwrap(); }));
    println!("max_keepdim(0): {:.1} ms", median_ms(|| { y.max_keepdim(0).unwrap(); }));
    println!("t().max_keepdim(1): {:.1} ms", median_ms(|| { y.t().unwrap().contiguous().unwrap().max_keepdim(1).unwrap(); }));
}
