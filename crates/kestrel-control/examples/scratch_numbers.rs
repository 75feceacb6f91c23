use kestrel_control::stability::bound::*;
use kestrel_control::stability::linear::*;
use kestrel_control::stability::sampled::*;
use kestrel_control::stability::*;
fn main() {
    let inp = BoundInputs { kx: 0.1, k1: 0.41, l: 0.77, l1: 0.75, l2: 0.26, mass_kg: 2.5, gravity_mps2: 9.81, thrust_margin_n: 0.1*2.5*9.81, max_attitude_error_rad: None };
    let r1 = bound_for_q_scale(&inp, 1.0).unwrap();
    println!("Q=I: lminP {} lmaxP {} vmax {} eta {} c {} e1 {} e2 {} e {}", r1.lambda_min_p, r1.lambda_max_p, r1.v_max, r1.eta_max, r1.c, r1.epsilon_star_1, r1.epsilon_star_2, r1.epsilon_star);
    let ro = optimise_q_scale(&inp).unwrap();
    println!("opt k {} : e1 {} e2 {} e {} c {}", ro.q_scale, ro.epsilon_star_1, ro.epsilon_star_2, ro.epsilon_star, ro.c);
    for eg_frac in [0.01, 0.1, 0.3, 0.5, 0.9] {
        let mut i2 = inp; i2.thrust_margin_n = eg_frac*2.5*9.81;
        let ro = optimise_q_scale(&i2).unwrap();
        println!("eg {eg_frac}: opt k {} : e {} c {}", ro.q_scale, ro.epsilon_star, ro.c);
    }
    let g = HoverGains { kx: 0.1, k1: 0.41, l: 0.77, l1: 0.75, l2: 0.26, epsilon: 0.3, gravity_mps2: 9.81 };
    let a = hover_matrix(&g, None);
    println!("sa {}", spectral_abscissa(&a));
    let m = epsilon_margins(|e| is_hurwitz(&hover_matrix(&g.with_epsilon(e), None)), 0.3, 1e-3, 100.0, 20, 1e-4);
    println!("cont margins {:?}", m);
    let m = epsilon_margins(|e| routh_hurwitz(&horizontal_polynomial(&g.with_epsilon(e))), 0.3, 1e-3, 100.0, 20, 1e-4);
    println!("routh margins {:?}", m);
    for hz in [100.0, 1000.0, 10000.0] {
        let lp = DeployedLoop { gains: g, actuator_lag_s: None, timing: LoopTiming::ideal(hz) };
        let t = std::time::Instant::now();
        println!("ideal {hz}: {:?} {:?}", analyse(&lp), t.elapsed());
    }
    let x4 = DeployedLoop { gains: g, actuator_lag_s: Some(0.03), timing: LoopTiming { step_s: 1e-3, imu_period_ticks: 6, imu_latency_ticks: 0, camera_period_ticks: 70, camera_latency_ticks: 40, guidance: GuidanceSchedule::OnPose } };
    let t = std::time::Instant::now();
    println!("x4: {:?} {:?}", analyse(&x4), t.elapsed());
    let mm = monodromy(&x4).unwrap();
    println!("gelfand {}", gelfand_radius(&mm, 40));
    let m = epsilon_margins(|e| is_stable(&DeployedLoop{gains: g.with_epsilon(e), ..x4}), 0.3, 1e-3, 1.0, 20, 1e-4);
    println!("x4 eps margins {:?}", m);
    let lat = largest_stable_integer(|l| is_stable(&DeployedLoop{timing: LoopTiming{camera_latency_ticks: l, ..x4.timing}, ..x4}), 40, 100000);
    println!("x4 lat {:?}", lat);
    let per = largest_stable_integer(|p| is_stable(&DeployedLoop{timing: LoopTiming{camera_period_ticks: p, ..x4.timing}, ..x4}), 70, 100000);
    println!("x4 per {:?}", per);
}
