//! The deepest interpenetration and the slowest stop over a few sequences of every split: the
//! numbers behind the simulator's solver settings (`cargo run -p video --example probe_contacts`).

use video::sim::{simulate_observed, SimConfig, Split};

fn main() {
    let mut worst = [0.0f32; 3];
    let mut at = [(0, 0); 3];
    for split in Split::ALL {
        for seq in 0..8 {
            let c = SimConfig { split, ..SimConfig::default() };
            let mut step = 0;
            simulate_observed(&c, 5, seq, &mut |s| {
                let p = s.world.penetrations();
                for k in 0..3 {
                    if p[k] > worst[k] {
                        worst[k] = p[k];
                        at[k] = (seq, step);
                    }
                }
                step += 1;
            });
        }
    }
    println!(
        "{{\"deepest_m\": {{\"pusher\": {}, \"wall\": {}, \"objects\": {}}}, \"at\": \"{at:?}\"}}",
        worst[0], worst[1], worst[2]
    );
}
