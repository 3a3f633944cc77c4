//! Diagnostic: the aiding's kinematic errors, and the PVT's velocity errors against their
//! sigmas, against the truth over a run in process, in 5 s / 10 s bins.
//! `cargo run --release -p navbox --example aiding_error -- default 'gnss.mode="spp"'`
use nalgebra::Vector3;
use navbox_system::inproc::run_in_process;
use navbox_system::scenario::load;

fn main() {
    let args: Vec<String> = std::env::args().skip(2).collect();
    let name = std::env::args().nth(1).unwrap_or("default".into());
    let sc = load(&name, &args).expect("scenario");
    let r = run_in_process(&sc).expect("run");
    let traj = navbox_trajectory::build(&sc.trajectory).unwrap();
    let mut bins: Vec<(f64, f64, f64, usize, u32)> = vec![(0.0, 0.0, 0.0, 0, 0); 200];
    for a in &r.aiding_delivered {
        let t = a.header.t_valid_ns as f64 * 1e-9;
        let tr = traj.truth(t);
        let ea = (Vector3::from(a.acc_ecef_mps2) - tr.acc_ecef_mps2).norm();
        let ev = (Vector3::from(a.vel_ecef_mps) - tr.vel_ecef_mps).norm();
        let ej = (Vector3::from(a.jerk_ecef_mps3) - tr.jerk_ecef_mps3).norm();
        let b = &mut bins[(t / 5.0) as usize];
        b.0 += ea * ea;
        b.1 += ev * ev;
        b.2 += ej * ej;
        b.3 += 1;
        b.4 |= a.flags;
    }
    for (i, b) in bins.iter().enumerate().filter(|b| b.1.3 > 0) {
        let n = b.3 as f64;
        println!(
            "{:4} s: acc err {:.4} m/s2, vel err {:.4} m/s, jerk err {:.3} m/s3, flags {}",
            i * 5,
            (b.0 / n).sqrt(),
            (b.1 / n).sqrt(),
            (b.2 / n).sqrt(),
            b.4
        );
    }

    let mut pb: Vec<(f64, f64, usize, u32)> = vec![(0.0, 0.0, 0, 0); 200];
    for p in &r.pvts {
        if p.flags & navbox_protocol::pvt_flags::VALID == 0 {
            continue;
        }
        let t = p.header.t_valid_ns as f64 * 1e-9;
        let tr = traj.truth(t);
        let b = &mut pb[(t / 10.0) as usize];
        b.0 += (Vector3::from(p.vel_ecef_mps) - tr.vel_ecef_mps).norm_squared();
        b.1 += p.vel_cov_ecef_m2ps2[0] + p.vel_cov_ecef_m2ps2[4] + p.vel_cov_ecef_m2ps2[8];
        b.2 += 1;
        b.3 |= p.flags;
    }
    for (i, b) in pb.iter().enumerate().filter(|b| b.1.2 > 0) {
        let n = b.2 as f64;
        println!(
            "{:4} s: pvt vel err {:.4} m/s (sigma {:.4}), flags {:#x}",
            i * 10,
            (b.0 / n).sqrt(),
            (b.1 / n).sqrt(),
            b.3
        );
    }
}
