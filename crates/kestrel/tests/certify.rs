//! Tests of `kestrel certify` / `kestrel plot` and of the analysis against the nonlinear
//! simulation (`kestrel_nodes::sim::run`).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use kestrel::certify::{self, Verdict};
use kestrel_config::StackConfig;
use kestrel_control::stability::linear::{epsilon_margins, hover_matrix};
use kestrel_control::stability::sampled::analyse;
use kestrel_control::stability::spectral_abscissa;
use kestrel_nodes::sim::{NoObserver, run};
use nalgebra::Vector3;
use std::path::Path;
use std::process::Command;

fn workspace_file(rel: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(rel)
}

fn load(rel: &str) -> StackConfig {
    kestrel_config::load(workspace_file(rel)).unwrap()
}

/// The paper's scenario with perfect sensors at `hz`, from a small offset (linear regime).
fn config(kx: f64, k1: f64, epsilon: f64, hz: f64, duration_s: f64, extra: &str) -> StackConfig {
    let text = format!(
        r#"
[vehicle]
mass_kg = 2.5
inertia_kgm2 = [0.13, 0.13, 0.16]
[position]
kx = {kx}
k1 = {k1}
[attitude]
epsilon = {epsilon}
l = 0.77
l1 = 0.75
l2 = 0.26
[plant]
step_hz = {hz}
actuators = "ideal"
[guidance]
setpoint_m = [0.0, 0.0, 1.0]
[scenario]
duration_s = {duration_s}
initial_position_m = [0.1, -0.1, 1.05]
{extra}
"#
    );
    kestrel_config::parse(&text, "test.toml").unwrap()
}

fn final_error_m(cfg: &StackConfig) -> f64 {
    let r = run(cfg, &mut NoObserver).unwrap();
    let p = r.final_truth.position_m;
    let e = (Vector3::new(p[0], p[1], p[2]) - cfg.setpoint_m()).norm();
    if e.is_finite() { e } else { f64::INFINITY }
}

/// The linearised ε limit (continuous time) predicts the nonlinear simulation: just below it the
/// run converges, just above it it does not. Gains kx = 0.5, k1 = 1 put the limit inside (0, 1].
#[test]
fn linearised_epsilon_limit_matches_the_nonlinear_simulation() {
    let (kx, k1, hz) = (0.5, 1.0, 500.0);
    let probe = config(kx, k1, 0.1, hz, 1.0, "");
    let g = certify::hover_gains(&probe);
    let limit = epsilon_margins(
        |e| spectral_abscissa(&hover_matrix(&g.with_epsilon(e), None)) < 0.0,
        0.1,
        1e-3,
        1.0,
        20,
        1e-4,
    )
    .unwrap()
    .upper
    .expect("a limit inside (0, 1]");
    assert!(limit > 0.3 && limit < 0.8, "limit {limit}");
    let initial = 0.1f64.hypot(0.1).hypot(0.05);
    for (factor, converges) in [(0.9, true), (1.1, false)] {
        let eps = limit * factor;
        let probe = config(kx, k1, eps, hz, 1.0, "");
        // The sampled analysis at the simulated rate agrees on the side of the limit, and gives
        // the run length: long enough for e^{±3} of the critical mode.
        let an = analyse(&certify::deployed_loop(&probe)).unwrap();
        assert_eq!(an.is_stable(), converges, "eps {eps}: {an:?}");
        let duration = (3.0 / an.decay_rate_per_s.abs()).clamp(30.0, 150.0).round();
        let cfg = config(kx, k1, eps, hz, duration, "");
        let err = final_error_m(&cfg);
        if converges {
            assert!(
                err < 0.2 * initial,
                "eps {eps}: final error {err} after {duration} s"
            );
        } else {
            assert!(
                err > 3.0 * initial,
                "eps {eps}: final error {err} after {duration} s"
            );
        }
    }
}

#[test]
fn verdicts_for_proven_beyond_proof_and_unstable_configs() {
    // The paper's own configuration: stable at hover as deployed, ε = 0.3 far above ε*.
    let paper = load("config/paper.toml");
    let (v, eps_star, rho) = certify::verdict(&paper).unwrap();
    assert_eq!(v, Verdict::StableBeyondProof);
    assert!(eps_star > 0.0 && eps_star < 0.3 && rho < 1.0);
    let x4 = load("config/x4flyer.toml");
    assert_eq!(certify::verdict(&x4).unwrap().0, Verdict::StableBeyondProof);

    // Proven: the paper's gains with ε below ε* (large thrust margin), on a plant fast enough
    // for the attitude gains ∝ 1/ε².
    let proven_extra = "[certify]\nthrust_margin_n = 22.0\n";
    let probe = config(0.1, 0.41, 0.3, 20_000.0, 1.0, proven_extra);
    let eps_star = certify::epsilon_star(&probe);
    assert!(eps_star > 1e-3, "{eps_star}");
    let proven = config(0.1, 0.41, 0.8 * eps_star, 20_000.0, 1.0, proven_extra);
    let (v, _, rho) = certify::verdict(&proven).unwrap();
    assert_eq!(v, Verdict::Proven, "rho {rho}");
    // The same ε on a 100 Hz plant: the sampled attitude loop is unstable.
    let fast_gains_slow_plant = config(0.1, 0.41, 0.8 * eps_star, 100.0, 1.0, proven_extra);
    assert_eq!(
        certify::verdict(&fast_gains_slow_plant).unwrap().0,
        Verdict::UnstableAsDeployed
    );

    // Unstable: the X4-flyer (166 Hz attitude loop) with ε = 0.02, below its sampled ε margin.
    let mut slow_camera = x4.clone();
    slow_camera.attitude.epsilon = 0.02;
    slow_camera.validate().unwrap();
    assert_eq!(
        certify::verdict(&slow_camera).unwrap().0,
        Verdict::UnstableAsDeployed
    );
    assert!(certify::gate(&slow_camera, false).is_err());
    assert_eq!(
        certify::gate(&slow_camera, true).unwrap(),
        Verdict::UnstableAsDeployed
    );
    assert_eq!(
        certify::gate(&paper, false).unwrap(),
        Verdict::StableBeyondProof
    );
    // The split gate of a lockstep `kestrel fly`: the same decisions, the
    // refusal before anything could start (in `gate_begin`).
    let refused = certify::gate_begin(&slow_camera, false).unwrap_err();
    assert!(
        refused.downcast_ref::<certify::GateRefusal>().is_some(),
        "{refused:#}"
    );
    assert_eq!(
        certify::gate_begin(&slow_camera, true)
            .unwrap()
            .finish()
            .unwrap(),
        Verdict::UnstableAsDeployed
    );
    assert_eq!(
        certify::gate_begin(&paper, false)
            .unwrap()
            .finish()
            .unwrap(),
        Verdict::StableBeyondProof
    );
    assert_eq!(
        certify::gate_begin(&proven, false)
            .unwrap()
            .finish()
            .unwrap(),
        Verdict::Proven
    );
}

#[test]
fn full_report_is_consistent() {
    let x4 = load("config/x4flyer.toml");
    let r = certify::analyse(&x4).unwrap();
    assert_eq!(r.verdict, Verdict::StableBeyondProof);
    let d = &r.deployed;
    assert_eq!(d.common_period_ticks, 210);
    assert_eq!(d.actuator_lag_s, Some(0.03));
    assert!(d.stable && d.spectral_radius < 1.0);
    // Margins bracket the configured values and are where stability is lost.
    let lat = d.max_camera_latency_ticks.unwrap();
    assert!(lat >= 40 && !d.max_camera_latency_at_search_limit);
    let with_latency = |ms: f64| {
        let mut c = x4.clone();
        c.camera.latency_ms = ms;
        analyse(&certify::deployed_loop(&c)).unwrap().is_stable()
    };
    assert!(with_latency(lat as f64) && !with_latency(lat as f64 + 1.0));
    let eps_min = d.epsilon_min.unwrap();
    assert!(eps_min < 0.3);
    let with_eps = |e: f64| {
        let mut lp = certify::deployed_loop(&x4);
        lp.gains = lp.gains.with_epsilon(e);
        analyse(&lp).unwrap().is_stable()
    };
    assert!(with_eps(eps_min + 2e-4) && !with_eps(eps_min - 2e-4));
    // Part 2: the paper's gains stay stable for every ε ≤ 1.
    assert!(r.hover.stable_for_all_epsilon_up_to_1);
    assert!(r.hover.epsilon_limit.unwrap() > 1.0);
    assert_eq!(r.hover.eigenvalues.len(), 15);
    // Part 1: optimal k beats Q = I; ε* = min(ε*1, ε*2).
    let b = &r.bound;
    let opt = b.q_optimal.as_ref().unwrap();
    assert!(opt.epsilon_star >= b.q_identity.as_ref().unwrap().epsilon_star);
    assert_eq!(opt.epsilon_star, opt.epsilon_star_1.min(opt.epsilon_star_2));
    // The verdict's ε* is the certificate's (Q = k I does not cover the initial state).
    assert!(!opt.condition_52 && !b.region_of_attraction_possible);
    assert_eq!(r.certificate.verdict, "proven");
    assert_eq!(Some(b.epsilon_star), r.certificate.epsilon_star);
    assert!(!b.epsilon_below_bound);
}

/// Issue 17: the paper's initial state is covered by a Q3 ⊗ I3 certificate with ε* ≥ 6.0e-5 (the
/// independent figure), which passes the independent check; re-checked here from the P and Q of
/// the JSON report, and a perturbed P from the report is caught.
#[test]
fn parallel_certificate_search_equals_the_serial_one() {
    // The search the gate runs (starts side by side) and the control crate's serial search
    // find the same certificate with the same evaluations, for a free and a fixed margin.
    use kestrel_control::stability::certificate::{SearchOptions, ThrustMargin, search};
    for (file, margin) in [
        ("config/paper.toml", ThrustMargin::Free),
        ("config/x4flyer.toml", ThrustMargin::Free),
        ("config/sitl.toml", ThrustMargin::Fixed),
    ] {
        let cfg = load(file);
        let inputs = certify::bound_inputs(&cfg);
        let region = certify::region(&cfg);
        let opts = SearchOptions {
            seed: 7,
            thrust_margin: margin,
            ..SearchOptions::default()
        };
        let mut seen = Vec::new();
        let par = certify::search_parallel(&inputs, &region, &opts, &mut |d, n| seen.push((d, n)));
        let ser = search(&inputs, &region, &opts, &mut |_, _| {});
        assert_eq!(par, ser, "{file}");
        assert!(par.evaluations > opts.starts * opts.iterations, "{file}");
        let n = opts.starts;
        assert_eq!(seen, (1..=n).map(|d| (d, n)).collect::<Vec<_>>(), "{file}");
    }
}

#[test]
fn certificate_covers_the_paper_initial_state() {
    use kestrel_control::stability::certificate::check;
    let paper = load("config/paper.toml");
    let r = certify::analyse(&paper).unwrap();
    let c = &r.certificate;
    assert_eq!(c.verdict, "proven", "{:?}", c.message);
    assert_eq!(c.region, "initial_state");
    let eps = c.epsilon_star.unwrap();
    assert!(eps >= 6.0e-5, "{eps}");
    assert!(c.v0.unwrap() < c.v_max.unwrap() && c.eta_max.unwrap() > 0.0);
    let k = c.check.as_ref().unwrap();
    assert!(
        k.passed && k.sigma_pd_at_0999 && !k.sigma_pd_at_1001,
        "{k:?}"
    );
    // Q = k I reproduces ε* = 6.015e-4 and cannot certify the state.
    let opt = r.bound.q_optimal.as_ref().unwrap();
    assert!(
        (opt.epsilon_star - 6.015e-4).abs() < 5e-7,
        "{}",
        opt.epsilon_star
    );
    assert!(!opt.condition_52 && !r.bound.region_of_attraction_possible);
    // From the JSON alone.
    let j = serde_json::to_value(&r).unwrap();
    let m = |key: &str| {
        let rows = j["certificate"][key].as_array().unwrap();
        nalgebra::DMatrix::from_fn(9, 9, |a, b| rows[a][b].as_f64().unwrap())
    };
    let (q, p) = (m("q"), m("p"));
    let mut inputs = certify::bound_inputs(&paper);
    inputs.thrust_margin_n = j["certificate"]["thrust_margin_n"].as_f64().unwrap();
    let region = certify::region(&paper);
    assert!(check(&inputs, &q, &p, eps, &region).passed());
    let mut bad = p.clone();
    bad[(1, 4)] *= 0.97;
    bad[(4, 1)] *= 0.97;
    let chk = check(&inputs, &q, &bad, eps, &region);
    assert!(!chk.passed(), "a perturbed P must fail the check");
}

/// The sensitivity of the as-deployed ε_min of config/x4flyer.toml to each factor, against the
/// figures found independently (issue 17): 0.0595; without rotor lag 0.0052; at 1 kHz attitude
/// 0.0529 (the bisection tolerance is 1e-4).
#[test]
fn sensitivity_reproduces_the_x4flyer_figures() {
    let x4 = load("config/x4flyer.toml");
    let rows = certify::sensitivity(&x4);
    let get = |f: &str| {
        rows.iter()
            .find(|r| r.factor == f)
            .and_then(|r| r.epsilon_min)
            .unwrap_or_else(|| panic!("{f}: {rows:?}"))
    };
    for (factor, want) in [
        ("as_configured", 0.0595),
        ("no_rotor_lag", 0.0052),
        ("attitude_at_plant_rate", 0.0529),
    ] {
        let got = get(factor);
        assert!((got - want).abs() <= 1.5e-4, "{factor}: {got} vs {want}");
    }
    // Camera period and latency do not move ε_min (they act on the slow loop).
    assert!((get("camera_at_plant_rate") - get("as_configured")).abs() < 2e-4);
    assert!((get("no_camera_latency") - get("as_configured")).abs() < 2e-4);
}

/// `kestrel certify --validate N` flies certified states; every one converges at 0.999 ε*, and
/// at the paper's ε = 0.3 too (ideal paper config).
#[test]
fn validate_flies_certified_states_and_they_converge() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("v.json");
    let o = kestrel()
        .args(["certify", "--validate", "3", "--config"])
        .arg(workspace_file("config/paper.toml"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("validate flights: 3/3"));
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let v = &j["validate"];
    assert_eq!(v["draws"], 3);
    assert_eq!(v["converged_certified"], 3, "{v}");
    assert_eq!(v["converged_configured"], 3, "{v}");
    assert_eq!(v["certified_diverged"].as_array().unwrap().len(), 0);
    let vmax = j["certificate"]["v_max"].as_f64().unwrap();
    for f in v["flights"].as_array().unwrap() {
        assert!(f["lyapunov_v0"].as_f64().unwrap() < vmax, "{f}");
        assert!(f["final_error_certified_m"].as_f64().unwrap() < 0.01);
    }
    // The draws are not all the scenario's state (they span the region).
    let xs: Vec<f64> = v["flights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["xi0_m"][0].as_f64().unwrap())
        .collect();
    assert!(xs.windows(2).all(|w| w[0] != w[1]));
}

/// A box of initial states: certified (and validated), and flagged when the scenario's state is
/// outside it.
#[test]
fn box_certificate_and_its_validation() {
    let extra = "[certify]\ninitial_position_error_m = [1.0, 1.0, 0.5]\ninitial_velocity_mps = [0.3, 0.3, 0.3]\ninitial_attitude_error_deg = 5.0\ninitial_angular_rate_rps = 0.2\n";
    let cfg = config(0.1, 0.41, 0.3, 1000.0, 20.0, extra);
    let (sec, found) = certify::certificate_section(&cfg, &mut |_, _| {});
    assert_eq!(sec.region, "box");
    assert!(found.is_some(), "{:?}", sec.message);
    assert!(sec.check.as_ref().unwrap().passed);
    // The scenario starts at ξ = (0.1, −0.1, 0.05): inside the box.
    assert_eq!(sec.verdict, "proven");
    let v = certify::validate::run(&cfg, 2).unwrap();
    assert_eq!(v.region, "box");
    assert_eq!(v.converged_certified, 2, "{v:?}");
    assert!(v.certified_diverged.is_empty());
    // A box that does not contain the scenario's state.
    let small = "[certify]\ninitial_position_error_m = [0.01, 0.01, 0.01]\n";
    let cfg = config(0.1, 0.41, 0.3, 1000.0, 20.0, small);
    let (sec, _) = certify::certificate_section(&cfg, &mut |_, _| {});
    assert_eq!(sec.verdict, "box_excludes_scenario_state");
    assert!(sec.message.unwrap().contains("certify.initial_"));
}

/// Bad input: a state outside every certificate (|X(0)| ≥ g/(2 K1), so S(0) ≥ ½ λmin(P)|X(0)|²
/// ≥ V_max for every Q), εg outside (0, m g), a negative box: each message names the field.
#[test]
fn bad_certify_inputs_name_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let base = std::fs::read_to_string(workspace_file("config/paper.toml")).unwrap();
    let write = |name: &str, text: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let far = write(
        "far.toml",
        base.replace(
            "initial_position_m = [4.0, -5.0, 2.5]",
            "initial_position_m = [15.0, 0.0, 1.0]",
        ),
    );
    assert_ne!(
        std::fs::read_to_string(&far).unwrap(),
        base,
        "replacement applied"
    );
    let o = kestrel()
        .args(["certify", "--config"])
        .arg(&far)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stdout}");
    assert!(
        stdout.contains("not_found") && stdout.contains("scenario.initial_position_m"),
        "{stdout}"
    );
    let o = kestrel()
        .args(["certify", "--validate", "2", "--config"])
        .arg(&far)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("scenario.initial_position_m"));
    for (name, section, field) in [
        (
            "eg_high.toml",
            "[certify]\nthrust_margin_n = 24.6\n",
            "certify.thrust_margin_n",
        ),
        (
            "eg_zero.toml",
            "[certify]\nthrust_margin_n = 0.0\n",
            "certify.thrust_margin_n",
        ),
        (
            "box_neg.toml",
            "[certify]\ninitial_position_error_m = [1.0, -0.5, 1.0]\n",
            "certify.initial_position_error_m",
        ),
    ] {
        let p = write(name, format!("{base}\n{section}"));
        let o = kestrel()
            .args(["certify", "--config"])
            .arg(&p)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{name}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(field), "{name}: {err}");
    }
}

fn kestrel() -> Command {
    Command::new(env!("CARGO_BIN_EXE_kestrel"))
}

#[test]
fn certify_cli_writes_documented_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("certify.json");
    let o = kestrel()
        .args(["certify", "--config"])
        .arg(workspace_file("config/x4flyer.toml"))
        .arg("--json")
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("verdict: stable_beyond_proof"), "{stdout}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(j["schema"], certify::SCHEMA);
    assert_eq!(j["verdict"], "stable_beyond_proof");
    for key in [
        "epsilon_star",
        "thrust_min_n",
        "thrust_max_n",
        "c_source",
        "q_identity",
        "q_optimal",
        "epsilon_below_bound",
        "region_of_attraction_possible",
    ] {
        assert!(j["bound"].get(key).is_some(), "bound.{key}");
    }
    for key in [
        "q3",
        "q",
        "p",
        "thrust_margin_n",
        "thrust_min_n",
        "thrust_max_n",
        "c",
        "v0",
        "v_max",
        "eta_max",
        "epsilon_star_1",
        "epsilon_star_2",
        "epsilon_star",
        "check",
        "verdict",
    ] {
        assert!(!j["certificate"][key].is_null(), "certificate.{key}");
    }
    assert_eq!(j["certificate"]["check"]["passed"], true);
    assert!(j["sensitivity"].as_array().unwrap().len() >= 3);
    for key in [
        "q_scale",
        "epsilon_star_1",
        "epsilon_star_2",
        "v0",
        "v_max",
        "condition_52",
    ] {
        assert!(
            j["bound"]["q_optimal"].get(key).is_some(),
            "q_optimal.{key}"
        );
    }
    for key in [
        "eigenvalues",
        "spectral_abscissa_per_s",
        "stable_for_all_epsilon_up_to_1",
    ] {
        assert!(j["hover"].get(key).is_some(), "hover.{key}");
    }
    for key in [
        "spectral_radius",
        "common_period_ticks",
        "epsilon_max",
        "epsilon_min",
        "max_guidance_period_ticks",
        "max_camera_latency_ticks",
    ] {
        assert!(j["deployed"].get(key).is_some(), "deployed.{key}");
    }
}

#[test]
fn sim_refuses_an_unstable_config_unless_allowed_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(workspace_file("config/x4flyer.toml"))
        .unwrap()
        .replace("epsilon = 0.3 ", "epsilon = 0.02")
        .replace("duration_s = 30.0", "duration_s = 2.0");
    let cfg = dir.path().join("slow.toml");
    std::fs::write(&cfg, text).unwrap();
    let refused = kestrel()
        .args(["sim", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.path().join("a"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stdout).contains("certify: unstable_as_deployed"));
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--allow-unstable"));
    assert!(!dir.path().join("a").join("trajectory.csv").exists());
    let allowed = kestrel()
        .args(["sim", "--allow-unstable", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.path().join("b"))
        .output()
        .unwrap();
    assert!(
        allowed.status.success(),
        "{}",
        String::from_utf8_lossy(&allowed.stderr)
    );
    for f in [
        "trajectory.csv",
        "fig2_position_attitude.png",
        "fig3_thrust_torque.svg",
        "fig4_attitude_error.png",
    ] {
        assert!(dir.path().join("b").join(f).exists(), "{f}");
    }
    // kestrel plot into another folder; --no-plot writes no figures.
    let figs = dir.path().join("figs");
    let o = kestrel()
        .arg("plot")
        .arg(dir.path().join("b"))
        .arg("--out")
        .arg(&figs)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(figs.join("fig2_position_attitude.svg").exists());
    let o = kestrel()
        .args(["sim", "--allow-unstable", "--no-plot", "--config"])
        .arg(&cfg)
        .arg("--out")
        .arg(dir.path().join("c"))
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(
        !dir.path()
            .join("c")
            .join("fig2_position_attitude.png")
            .exists()
    );
    // plot of a folder without trajectory.csv fails and names it.
    let o = kestrel().arg("plot").arg(dir.path()).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("trajectory.csv"));
}

/// The gate's ε* cache leaves `stack.instance` and `scenario.duration_s`
/// out of its key (every test and bench run has its own instance): the
/// search must then not depend on them. Checked on the search itself.
#[test]
fn epsilon_star_depends_on_neither_the_instance_nor_the_duration() {
    let cfg = load("config/paper.toml");
    let mut run = cfg.clone();
    run.stack.instance = "another-instance".into();
    run.scenario.duration_s = cfg.scenario.duration_s / 3.0;
    assert_eq!(
        certify::epsilon_star(&cfg).to_bits(),
        certify::epsilon_star(&run).to_bits()
    );
}
