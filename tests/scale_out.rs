//! One batch over three server processes gives, byte for byte, what one server gives for the
//! same seed: the typed client's `ShardedSession` against a single session.

use uav_env_client::{
    Client, ClientOptions, LocalServer, LocalServerOptions, SessionOptions, ShardedSession,
    StepOutput,
};
use uav_env_contract_tests::server_binary;

fn server() -> LocalServer {
    LocalServer::start_with(LocalServerOptions {
        binary: Some(server_binary()),
        ..LocalServerOptions::default()
    })
    .expect("start uav-env-server")
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Everything of a step output, floats as bits, episode ends with their final observations.
fn fingerprint(o: &StepOutput) -> Vec<u64> {
    let mut f: Vec<u64> = bits(&o.observations).into_iter().map(u64::from).collect();
    f.extend(bits(&o.rewards).into_iter().map(u64::from));
    for flags in [
        &o.terminated,
        &o.truncated,
        &o.active,
        &o.episode_start,
        &o.arena_done,
    ] {
        f.extend(flags.iter().map(|&b| u64::from(b)));
    }
    for e in &o.episode_ends {
        f.extend([u64::from(e.arena), u64::from(e.uav)]);
        if let Some(t) = &e.final_observation {
            f.extend(t.data.iter().map(|&b| u64::from(b)));
        }
    }
    f
}

/// Actions toward each UAV's target, read from the observation: a deterministic policy whose
/// episodes end (arrivals, collisions) within the run.
fn policy(obs: &[f32], obs_dim: usize, act_dim: usize, target: usize, t: usize) -> Vec<f32> {
    obs.chunks(obs_dim)
        .enumerate()
        .flat_map(|(row, o)| {
            let wobble = ((row + t) % 7) as f32 * 0.05;
            (0..act_dim).map(move |k| o[target + k] + if k == 0 { wobble } else { -wobble })
        })
        .collect()
}

#[tokio::test]
async fn three_servers_reproduce_one() {
    let single = server();
    let shards: Vec<LocalServer> = (0..3).map(|_| server()).collect();
    let one = Client::connect(single.addr()).await.expect("connect");
    let addrs: Vec<&str> = shards.iter().map(LocalServer::addr).collect();
    let many = Client::connect_all(&addrs, ClientOptions::default())
        .await
        .expect("connect all");
    assert_eq!(many.len(), 3);

    let options = SessionOptions {
        seed: 1234,
        ..SessionOptions::new("dynamic", 7)
    };
    let whole = ShardedSession::create(std::slice::from_ref(&one), options.clone())
        .await
        .expect("one server");
    let spread = ShardedSession::create(&many, options)
        .await
        .expect("three servers");
    let counts: Vec<usize> = spread
        .shards()
        .iter()
        .map(|s| s.session.num_arenas())
        .collect();
    assert_eq!(counts, vec![3, 2, 2]);
    assert_eq!(spread.shape(), whole.shape());

    let a = whole.reset(None, &[]).await.expect("reset");
    let b = spread.reset(None, &[]).await.expect("reset");
    assert_eq!(bits(&a.observations), bits(&b.observations));
    assert_eq!(a.active, b.active);

    let spec = whole.spec();
    let target = spec
        .obs_layout
        .iter()
        .find(|s| s.name == "target_direction")
        .expect("target_direction")
        .offset as usize;
    let (od, ad) = (spec.obs_dim as usize, spec.act_dim as usize);
    let mut obs = a.observations;
    let mut ends = 0;
    for t in 0..150 {
        let actions = policy(&obs, od, ad, target, t);
        let x = whole.step(&actions).await.expect("step one");
        let y = spread.step(&actions).await.expect("step three");
        assert_eq!(fingerprint(&x), fingerprint(&y), "step {t} differs");
        assert_eq!(x.episode_ends, y.episode_ends, "step {t}");
        ends += x.episode_ends.len();
        obs = x.observations;
    }
    assert!(
        ends > 0,
        "no episode ended: the comparison missed the episode ends"
    );

    // A reset of some arenas with new seeds, given in global indices.
    let mask: Vec<bool> = (0..7).map(|i| i % 3 == 1).collect();
    let a = whole.reset(Some(&mask), &[(4, 99)]).await.expect("reset");
    let b = spread.reset(Some(&mask), &[(4, 99)]).await.expect("reset");
    assert_eq!(bits(&a.observations), bits(&b.observations));
    whole.close().await.expect("close");
    spread.close().await.expect("close");
}

#[tokio::test]
async fn dns_targets_resolve_to_every_address() {
    let s = server();
    let port = s.addr().rsplit_once(':').expect("port").1.to_owned();
    let clients = Client::connect_all(
        &[format!("dns:///127.0.0.1:{port}")],
        ClientOptions::default(),
    )
    .await
    .expect("connect through a dns: target");
    assert_eq!(clients.len(), 1);
    assert_eq!(clients[0].addr(), s.addr());
    clients[0].server_info().await.expect("call");
    let direct = Client::connect(&format!("dns:///127.0.0.1:{port}")).await;
    assert!(
        direct.is_err(),
        "Client::connect must point dns: targets to connect_all"
    );
}
