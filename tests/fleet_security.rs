//! Fault test (issue 9, item 4, security): the committed fleet router config
//! `deploy/zenohd.json5` (mutual TLS and access control) and the client
//! configs `deploy/zenoh-{robot,base}-tls.json5` are loaded as they are, with
//! only the certificate folder and the port substituted, and shown to hold:
//! a client without a fleet certificate cannot open a session; robot
//! `husky-1` publishes its own keys but not another robot's, nor commands, nor
//! target reports, nor another robot's presence; the base station commands
//! robots; and a real base station ingests a robot's detector stream (late
//! joiner recovery from the publisher's cache included) through the router.
//! The router runs in-process (`zenoh::open` in router mode, the same code
//! zenohd runs); certificates are made at run time with rcgen, so no key is
//! committed.

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::base::{line_samples, metric_value, test_accounts, test_config};
use demine_common::keys::{self, RobotTopic};
use demine_common::protocol::{DetectorBatch, Message, encode};
use demine_link::ZenohSettings;
use rcgen::{
    BasicConstraints, Certificate, CertificateParams, DistinguishedName, DnType,
    ExtendedKeyUsagePurpose, IsCa, KeyPair, KeyUsagePurpose,
};
use tokio::sync::mpsc;
use zenoh::sample::Sample;

/// The base station's id and the CN its certificate carries (deploy/zenohd.json5).
const BASE_ID: &str = "tent";
const BASE_CN: &str = "base-tent";
const HUSKY_1: &str = "husky-1";
const HUSKY_2: &str = "husky-2";
/// Where the committed configs expect certificates and the router.
const DEPLOY_CERTS: &str = "/etc/demine/certs/";
const DEPLOY_LISTEN: &str = "tls/0.0.0.0:7447";
const DEPLOY_ROUTER: &str = "tls/router.demine.lan:7447";
/// Bounded wait for everything network.
const WAIT: Duration = Duration::from_secs(20);

/// A certificate authority: its certificate and key.
struct Ca {
    cert: Certificate,
    key: KeyPair,
}

fn new_ca(cn: &str) -> Ca {
    let key = KeyPair::generate().expect("CA key");
    let mut params = CertificateParams::new(Vec::<String>::new()).expect("CA params");
    let mut dn = DistinguishedName::new();
    dn.push(DnType::OrganizationName, "demine test");
    dn.push(DnType::CommonName, cn);
    params.distinguished_name = dn;
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    let cert = params.self_signed(&key).expect("CA certificate");
    Ca { cert, key }
}

/// Test certificates in the layout of deploy/make-certs.sh: one folder per
/// node holding `ca.crt` and its own `{stem}.crt` / `{stem}.key`.
struct Pki {
    root: PathBuf,
}

impl Pki {
    fn make(root: PathBuf) -> Self {
        let fleet = new_ca("demine fleet CA (test)");
        let pki = Self { root };
        pki.issue(
            &fleet,
            &fleet,
            "router",
            "router",
            "demine-router",
            &["localhost", "127.0.0.1"],
        );
        pki.issue(&fleet, &fleet, BASE_CN, "base", BASE_CN, &[BASE_CN]);
        for robot in [HUSKY_1, HUSKY_2] {
            pki.issue(&fleet, &fleet, robot, "robot", robot, &[robot]);
        }
        // A certificate claiming to be husky-1 from a CA the fleet does not
        // trust; it trusts the fleet CA itself, so only its own cert is wrong.
        let rogue = new_ca("rogue CA");
        pki.issue(&rogue, &fleet, "rogue", "robot", HUSKY_1, &[HUSKY_1]);
        pki
    }

    /// Writes `{node}/{stem}.crt|key` signed by `signer` and `{node}/ca.crt` = `trusted`.
    fn issue(&self, signer: &Ca, trusted: &Ca, node: &str, stem: &str, cn: &str, sans: &[&str]) {
        let dir = self.node(node);
        std::fs::create_dir_all(&dir).expect("cert folder");
        let key = KeyPair::generate().expect("leaf key");
        let sans: Vec<String> = sans.iter().map(|s| s.to_string()).collect();
        let mut params = CertificateParams::new(sans).expect("leaf params");
        let mut dn = DistinguishedName::new();
        dn.push(DnType::OrganizationName, "demine test");
        dn.push(DnType::CommonName, cn);
        params.distinguished_name = dn;
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        params.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let cert = params
            .signed_by(&key, &signer.cert, &signer.key)
            .expect("signed leaf");
        std::fs::write(dir.join(format!("{stem}.crt")), cert.pem()).expect("write cert");
        std::fs::write(dir.join(format!("{stem}.key")), key.serialize_pem()).expect("write key");
        std::fs::write(dir.join("ca.crt"), trusted.cert.pem()).expect("write ca");
    }

    fn node(&self, node: &str) -> PathBuf {
        self.root.join(node)
    }
}

/// A committed file under deploy/ with each `(from, to)` replaced; every
/// `from` must occur, so the test notices when the file changes shape.
fn deploy_file(name: &str, substitutions: &[(&str, String)]) -> String {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("deploy")
        .join(name);
    let mut text = std::fs::read_to_string(&path).expect("read a deploy config");
    for (from, to) in substitutions {
        assert!(text.contains(from), "{name} no longer mentions {from:?}");
        text = text.replace(from, to);
    }
    text
}

fn certs_of(pki: &Pki, node: &str) -> String {
    format!("{}/", pki.node(node).display())
}

/// deploy/zenohd.json5 for this test: its certificates, a loopback port.
fn router_config(pki: &Pki, port: u16) -> zenoh::Config {
    let text = deploy_file(
        "zenohd.json5",
        &[
            (DEPLOY_CERTS, certs_of(pki, "router")),
            (DEPLOY_LISTEN, format!("tls/127.0.0.1:{port}")),
        ],
    );
    zenoh::Config::from_json5(&text).expect("deploy/zenohd.json5 is a valid zenoh config")
}

/// A node's client settings as a deployment writes them: `config_file` is
/// the committed client JSON5 with this node's certificate folder.
fn client_settings(pki: &Pki, file: &str, node: &str, port: u16) -> ZenohSettings {
    let text = deploy_file(
        file,
        &[
            (DEPLOY_CERTS, certs_of(pki, node)),
            (DEPLOY_ROUTER, format!("tls/127.0.0.1:{port}")),
        ],
    );
    let path = pki.root.join(format!("{node}.json5"));
    std::fs::write(&path, text).expect("write client config");
    ZenohSettings {
        config_file: Some(path),
        ..ZenohSettings::default()
    }
}

fn robot_settings(pki: &Pki, node: &str, port: u16) -> ZenohSettings {
    client_settings(pki, "zenoh-robot-tls.json5", node, port)
}

fn base_settings(pki: &Pki, port: u16) -> ZenohSettings {
    client_settings(pki, "zenoh-base-tls.json5", BASE_CN, port)
}

async fn open(settings: &ZenohSettings, who: &str) -> zenoh::Session {
    tokio::time::timeout(WAIT, demine_link::open(settings))
        .await
        .unwrap_or_else(|_| panic!("{who}: zenoh open timed out"))
        .unwrap_or_else(|e| panic!("{who}: zenoh open failed: {e}"))
}

/// Asserts that a client with this config cannot open a session.
async fn assert_refused(mut cfg: zenoh::Config, who: &str) {
    // Give up after a few seconds instead of retrying forever.
    cfg.insert_json5("connect/timeout_ms", "3000")
        .expect("connect timeout");
    // An error or no session within WAIT both mean refused.
    if let Ok(Ok(session)) = tokio::time::timeout(WAIT, zenoh::open(cfg)).await {
        let _ = session.close().await;
        panic!("{who}: opened a session through the mTLS router");
    }
}

/// Every sample a subscriber sees, as (key, payload).
type Seen = mpsc::UnboundedReceiver<(String, Vec<u8>)>;

async fn watch(session: &zenoh::Session, key: &str) -> (zenoh::pubsub::Subscriber<()>, Seen) {
    let (tx, rx) = mpsc::unbounded_channel();
    let sub = session
        .declare_subscriber(key)
        .callback(move |s: Sample| {
            let _ = tx.send((s.key_expr().to_string(), s.payload().to_bytes().to_vec()));
        })
        .await
        .expect("declare subscriber");
    (sub, rx)
}

/// Waits for a sample with this payload, returning what came before it.
async fn until(rx: &mut Seen, payload: &[u8], what: &str) -> Vec<(String, Vec<u8>)> {
    let mut before = Vec::new();
    let fut = async {
        while let Some((k, p)) = rx.recv().await {
            if p == payload {
                return;
            }
            before.push((k, p));
        }
    };
    tokio::time::timeout(WAIT, fut)
        .await
        .unwrap_or_else(|_| panic!("timed out waiting for {what}"));
    before
}

fn drain(rx: &mut Seen) -> Vec<String> {
    let mut keys = Vec::new();
    while let Ok((k, _)) = rx.try_recv() {
        keys.push(k);
    }
    keys
}

async fn put(session: &zenoh::Session, key: &str, payload: &[u8]) {
    session
        .put(key, payload.to_vec())
        .await
        .unwrap_or_else(|e| panic!("put on {key}: {e}"));
}

/// Publishes `payload` on `key` until `rx` sees it: subscriptions propagate
/// through the router asynchronously.
async fn put_until_seen(session: &zenoh::Session, key: &str, rx: &mut Seen, payload: &[u8]) {
    let fut = async {
        loop {
            put(session, key, payload).await;
            let seen = tokio::time::timeout(Duration::from_millis(200), rx.recv()).await;
            if matches!(seen, Ok(Some((_, ref p))) if p == payload) {
                return;
            }
        }
    };
    tokio::time::timeout(WAIT, fut)
        .await
        .unwrap_or_else(|_| panic!("{key} never got through"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mtls_and_acl_keep_every_node_to_its_own_keys() {
    let pki = Pki::make(common::temp_dir("fleet-pki"));
    let port = common::free_port();
    let router = tokio::time::timeout(WAIT, zenoh::open(router_config(&pki, port)))
        .await
        .expect("router opens in time")
        .expect("the in-process router starts with deploy/zenohd.json5");

    // (a) No certificate, a certificate from another CA, plain TCP: refused.
    let mut no_cert = robot_settings(&pki, HUSKY_1, port)
        .to_config()
        .expect("robot config");
    no_cert
        .insert_json5("transport/link/tls/enable_mtls", "false")
        .expect("mtls off");
    assert_refused(no_cert, "a client without a certificate").await;
    let rogue = robot_settings(&pki, "rogue", port)
        .to_config()
        .expect("rogue config");
    assert_refused(rogue, "a client whose certificate is from another CA").await;
    let plain = ZenohSettings {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohSettings::default()
    };
    assert_refused(plain.to_config().expect("tcp config"), "a plain TCP client").await;

    // The fleet: a base station and two robots, each with its own certificate.
    let base = open(&base_settings(&pki, port), "base").await;
    let husky1 = open(&robot_settings(&pki, HUSKY_1, port), HUSKY_1).await;
    let husky2 = open(&robot_settings(&pki, HUSKY_2, port), HUSKY_2).await;
    // husky-1's command listener in a session of its own: a session delivers
    // its own puts to its own subscribers without the router.
    let husky1_cmd = open(&robot_settings(&pki, HUSKY_1, port), HUSKY_1).await;

    let (_s1, mut at_base) = watch(&base, "demine/**").await;
    let (_s2, mut cmd1) = watch(&husky1_cmd, &keys::robot_key(HUSKY_1, RobotTopic::Cmd)).await;
    let (_s3, mut cmd2) = watch(&husky2, &keys::robot_key(HUSKY_2, RobotTopic::Cmd)).await;
    let (_s4, mut stored1) =
        watch(&husky1_cmd, &keys::robot_key(HUSKY_1, RobotTopic::Stored)).await;

    // (b) husky-1's own telemetry reaches the base station...
    let own = keys::robot_key(HUSKY_1, RobotTopic::Telemetry);
    put_until_seen(&husky1, &own, &mut at_base, b"husky-1 telemetry").await;
    // ... its forgeries do not: another robot's data, commands to itself, to
    // another robot and to all robots, a target report.
    let forgeries = [
        keys::robot_key(HUSKY_2, RobotTopic::Telemetry),
        keys::robot_key(HUSKY_2, RobotTopic::Alarm),
        keys::robot_key(HUSKY_2, RobotTopic::Detector),
        keys::robot_key(HUSKY_1, RobotTopic::Cmd),
        keys::robot_key(HUSKY_2, RobotTopic::Cmd),
        keys::all_robots(RobotTopic::Cmd),
        keys::target_key(BASE_ID),
        // Acknowledging its own spool (or another robot's) unstored.
        keys::robot_key(HUSKY_1, RobotTopic::Stored),
        keys::robot_key(HUSKY_2, RobotTopic::Stored),
    ];
    for key in &forgeries {
        put(&husky1, key, b"forged").await;
    }
    // A forged presence token for husky-2.
    let forged_token = husky1
        .liveliness()
        .declare_token(keys::robot_key(HUSKY_2, RobotTopic::Alive))
        .await
        .expect("declare token (dropped by the router)");
    let own_token = husky1
        .liveliness()
        .declare_token(keys::robot_key(HUSKY_1, RobotTopic::Alive))
        .await
        .expect("declare own token");
    // The same session, same link: once this arrives, the forgeries would have.
    put(&husky1, &own, b"after the forgeries").await;
    let before = until(&mut at_base, b"after the forgeries", "husky-1's sentinel").await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    let leaked: Vec<String> = before
        .into_iter()
        .map(|(k, _)| k)
        .chain(drain(&mut at_base))
        .filter(|k| k != &own)
        .collect();
    assert!(leaked.is_empty(), "forged puts got through: {leaked:?}");
    assert!(drain(&mut cmd1).is_empty(), "husky-1 commanded itself");
    assert!(drain(&mut cmd2).is_empty(), "husky-1 commanded husky-2");
    assert!(
        drain(&mut stored1).is_empty(),
        "husky-1 acknowledged its own spool"
    );
    let alive: Vec<String> = tokio::time::timeout(WAIT, async {
        let replies = base
            .liveliness()
            .get(keys::all_robots(RobotTopic::Alive))
            .await
            .expect("liveliness get");
        let mut alive = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                alive.push(s.key_expr().to_string());
            }
        }
        alive
    })
    .await
    .expect("liveliness get in time");
    assert_eq!(
        alive,
        vec![keys::robot_key(HUSKY_1, RobotTopic::Alive)],
        "only husky-1's own token is seen"
    );
    drop((forged_token, own_token));

    // (c) The base station commands both robots.
    put_until_seen(
        &base,
        &keys::robot_key(HUSKY_1, RobotTopic::Cmd),
        &mut cmd1,
        b"pause husky-1",
    )
    .await;
    put_until_seen(
        &base,
        &keys::robot_key(HUSKY_2, RobotTopic::Cmd),
        &mut cmd2,
        b"pause husky-2",
    )
    .await;
    // ... and acknowledges what it stored.
    put_until_seen(
        &base,
        &keys::robot_key(HUSKY_1, RobotTopic::Stored),
        &mut stored1,
        b"stored husky-1",
    )
    .await;

    for s in [base, husky1, husky1_cmd, husky2, router] {
        let _ = s.close().await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_base_station_ingests_a_robot_through_the_secured_router() {
    use zenoh_ext::{AdvancedPublisherBuilderExt, CacheConfig, MissDetectionConfig};

    let pki = Pki::make(common::temp_dir("fleet-pki-base"));
    let port = common::free_port();
    let router = tokio::time::timeout(WAIT, zenoh::open(router_config(&pki, port)))
        .await
        .expect("router opens in time")
        .expect("router starts");

    // husky-1 publishes its detector stream as the robot agent does (an
    // advanced publisher with a cache) before any base station runs.
    let husky1 = open(&robot_settings(&pki, HUSKY_1, port), HUSKY_1).await;
    let _token = husky1
        .liveliness()
        .declare_token(keys::robot_key(HUSKY_1, RobotTopic::Alive))
        .await
        .expect("robot token");
    let detector = husky1
        .declare_publisher(keys::robot_key(HUSKY_1, RobotTopic::Detector))
        .encoding(demine_link::cbor())
        .cache(CacheConfig::default().max_samples(100))
        .sample_miss_detection(MissDetectionConfig::default().heartbeat(Duration::from_millis(500)))
        .publisher_detection()
        .await
        .expect("advanced publisher");
    let batch = |first, n| {
        encode(&Message::DetectorBatch(DetectorBatch {
            robot_id: HUSKY_1.into(),
            samples: line_samples(first, n),
        }))
    };
    detector.put(batch(0, 10)).await.expect("early batch");

    // The base station, a client of the router with its own certificate.
    let mut cfg = test_config("fleet-base");
    cfg.base_id = BASE_ID.into();
    cfg.robots = vec![HUSKY_1.into(), HUSKY_2.into()];
    cfg.zenoh = base_settings(&pki, port);
    let running = tokio::time::timeout(
        Duration::from_secs(30),
        demine_basestation::start(cfg, test_accounts()),
    )
    .await
    .expect("base station starts in time")
    .expect("base station starts as a TLS client");
    let http = running.http_addr;
    let metric = |name: &'static str| async move {
        let (status, text) = common::http_get(http, "/metrics").await;
        assert_eq!(status, 200, "{text}");
        metric_value(&text, name)
    };

    // The early batch comes from the publisher's cache (query and reply
    // through the router), the next one live; presence arrives too.
    common::wait_for("the cached batch", WAIT, || async {
        (metric("demine_samples_stored_total").await >= 10).then_some(())
    })
    .await;
    detector.put(batch(10, 5)).await.expect("live batch");
    // husky-1 forging husky-2's detector stream: dropped by the router.
    husky1
        .put(
            keys::robot_key(HUSKY_2, RobotTopic::Detector),
            encode(&Message::DetectorBatch(DetectorBatch {
                robot_id: HUSKY_2.into(),
                samples: line_samples(0, 7),
            })),
        )
        .encoding(demine_link::cbor())
        .await
        .expect("forged put");
    common::wait_for("the live batch and presence", WAIT, || async {
        (metric("demine_samples_stored_total").await >= 15
            && metric("demine_robots_online").await == 1)
            .then_some(())
    })
    .await;

    // The robot sees the base station's liveliness token (its link watch).
    let bases = tokio::time::timeout(WAIT, async {
        let replies = husky1
            .liveliness()
            .get(keys::all_bases_alive())
            .await
            .expect("liveliness get");
        let mut keys = Vec::new();
        while let Ok(r) = replies.recv_async().await {
            if let Ok(s) = r.result() {
                keys.push(s.key_expr().to_string());
            }
        }
        keys
    })
    .await
    .expect("liveliness get in time");
    assert_eq!(bases, vec![keys::base_alive_key(BASE_ID)]);

    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(metric("demine_samples_stored_total").await, 15);
    assert_eq!(
        metric("demine_bad_key_total").await,
        0,
        "the forgery reached the base"
    );
    let (status, robots) = common::http_get(http, "/api/robots").await;
    assert_eq!(status, 200);
    assert!(!robots.contains(HUSKY_2), "{robots}");

    tokio::time::timeout(Duration::from_secs(30), running.stop())
        .await
        .expect("base station stops in time");
    let _ = husky1.close().await;
    let _ = router.close().await;
}
