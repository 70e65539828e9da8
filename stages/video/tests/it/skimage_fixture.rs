//! PSNR and SSIM against scikit-image (`tools/video_metrics_fixture.py` wrote the numbers to
//! `fixtures/skimage_metrics.json`). The images are rebuilt here from the fixture's recipes with
//! the same integer arithmetic as the script; checksums guard against a drift between the two.

use serde_json::Value;
use video::metrics::{psnr, Ssim};

/// lowbias32, as in the script.
fn mix(x: u64) -> u64 {
    let mut x = x as u32;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7FEB_352D);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846C_A68B);
    x ^= x >> 16;
    x as u64
}

fn base(kind: &str, h: usize, w: usize, c: usize, seed: u64) -> Vec<u8> {
    let rects: Vec<(usize, usize, usize, Vec<i64>)> = (0..3u64)
        .map(|k| {
            let r0 = (mix(seed * 7 + k * 3 + 1) % h as u64) as usize;
            let q0 = (mix(seed * 7 + k * 3 + 2) % w as u64) as usize;
            let size = 3 + (mix(seed * 7 + k * 3 + 3) % (h as u64 / 3).max(1)) as usize;
            let color =
                (0..c as u64).map(|ch| (mix(seed * 11 + k * 5 + ch) % 256) as i64).collect();
            (r0, q0, size, color)
        })
        .collect();
    let mut out = vec![0u8; h * w * c];
    for r in 0..h {
        for q in 0..w {
            for ch in 0..c {
                let i = (r * w + q) * c + ch;
                let v: i64 = match kind {
                    "noise" => (mix(seed * 2_654_435_761 + i as u64) & 255) as i64,
                    "gradient" => {
                        ((r * 3 + q * 2 + ch * 40) * 255 / (3 * (h - 1) + 2 * (w - 1) + 80)) as i64
                    }
                    _ => {
                        let mut v = 170
                            + ch as i64 * 10
                            + (mix(seed * 2_654_435_761 + i as u64) % 9) as i64
                            - 4;
                        for (r0, q0, size, color) in &rects {
                            if (*r0..r0 + size).contains(&r) && (*q0..q0 + size).contains(&q) {
                                v = color[ch];
                            }
                        }
                        v
                    }
                };
                out[i] = v as u8;
            }
        }
    }
    out
}

fn perturb(img: &[u8], how: &str, h: usize, w: usize, c: usize, arg: &[i64], seed: u64) -> Vec<u8> {
    match how {
        "noise" => {
            let a = arg[0];
            img.iter()
                .enumerate()
                .map(|(i, &v)| {
                    let d = (mix(seed * 40503 + i as u64) % (2 * a as u64 + 1)) as i64 - a;
                    (v as i64 + d).clamp(0, 255) as u8
                })
                .collect()
        }
        "shift" => {
            let (dy, dx) = (arg[0], arg[1]);
            let mut out = vec![0u8; img.len()];
            for r in 0..h {
                for q in 0..w {
                    let rs = (r as i64 - dy).clamp(0, h as i64 - 1) as usize;
                    let qs = (q as i64 - dx).clamp(0, w as i64 - 1) as usize;
                    for ch in 0..c {
                        out[(r * w + q) * c + ch] = img[(rs * w + qs) * c + ch];
                    }
                }
            }
            out
        }
        "contrast" => img.iter().map(|&v| (v as u32 * 3 / 4 + 32) as u8).collect(),
        other => panic!("unknown perturbation {other}"),
    }
}

#[test]
fn psnr_and_ssim_match_scikit_image() {
    let fixture: Value =
        serde_json::from_str(include_str!("../../fixtures/skimage_metrics.json")).unwrap();
    let cases = fixture["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 10);
    let mut ssim = Ssim::default();
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let u = |k: &str| case[k].as_u64().unwrap() as usize;
        let (h, w, c) = (u("h"), u("w"), u("c"));
        let seed = case["seed"].as_u64().unwrap();
        let a = base(case["kind"].as_str().unwrap(), h, w, c, seed);
        let second = case["second"].as_array().unwrap();
        let how = second[0].as_str().unwrap();
        let b = if how == "other" {
            base(second[1].as_str().unwrap(), h, w, c, second[2].as_u64().unwrap())
        } else {
            let arg: Vec<i64> =
                second[1].as_array().unwrap().iter().map(|v| v.as_i64().unwrap()).collect();
            perturb(&a, how, h, w, c, &arg, second[2].as_u64().unwrap())
        };
        let sum = |img: &[u8]| img.iter().map(|&v| v as u64).sum::<u64>();
        assert_eq!(sum(&a), case["checksum_a"].as_u64().unwrap(), "{name}: first image differs");
        assert_eq!(sum(&b), case["checksum_b"].as_u64().unwrap(), "{name}: second image differs");
        let want_ssim = case["ssim"].as_f64().unwrap();
        let want_psnr = case["psnr"].as_f64().unwrap();
        let got_ssim = ssim.ssim(&a, &b, h, w, c).unwrap();
        let got_psnr = psnr(&a, &b);
        assert!((got_ssim - want_ssim).abs() < 1e-5, "{name}: ssim {got_ssim} vs {want_ssim}");
        assert!((got_psnr - want_psnr).abs() < 1e-5, "{name}: psnr {got_psnr} vs {want_psnr}");
        // Much closer in fact: the same f64 formulas, summed in another order.
        assert!((got_ssim - want_ssim).abs() < 1e-10, "{name}: ssim {got_ssim} vs {want_ssim}");
    }
}
