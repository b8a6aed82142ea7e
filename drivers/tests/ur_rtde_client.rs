//! RTDE client against an in-test fake controller: handshake, v2→v1 fallback, typed state,
//! inputs, NOT_FOUND / IN_USE / refused version, malformed packages, reconnection.

mod ur_support;

use drivers::ur::rtde::{
    Backoff, Direction, InputSpec, LinkState, ProtocolVersion, RtdeClient, RtdeConfig, RtdeError,
    Value,
};
use std::time::Duration;
use ur_support::{start, FakeConfig};

drivers::rtde_recipe! {
    pub struct State {
        pub timestamp: f64 = "timestamp",
        pub actual_q: [f64; 6] = "actual_q",
        pub robot_mode: i32 = "robot_mode",
        pub echo: i32 = "input_int_register_24",
    }
}

drivers::rtde_recipe! {
    pub struct Cmd {
        pub id: i32 = "input_int_register_24",
        pub x: f64 = "input_double_register_24",
    }
}

drivers::rtde_recipe! {
    pub struct Watchdog {
        pub tick: i32 = "input_int_register_25",
    }
}

fn cfg(addr: &str) -> RtdeConfig {
    let mut c = RtdeConfig::new(addr);
    c.frequency = 250.0;
    c.reply_timeout = Duration::from_millis(500);
    c.stall_timeout = Duration::from_millis(300);
    c.reconnect = Backoff {
        initial: Duration::from_millis(20),
        max: Duration::from_millis(200),
        max_attempts: Some(20),
    };
    c
}

#[tokio::test]
async fn v2_handshake_state_and_inputs() {
    let fake = start(FakeConfig::default(), "127.0.0.21").await;
    fake.state.lock().unwrap().outputs.insert(
        "actual_q".into(),
        Value::Vector6d([0.1, -1.2, 1.3, 0.0, 1.57, -0.5]),
    );
    fake.state
        .lock()
        .unwrap()
        .outputs
        .insert("robot_mode".into(), Value::Int32(7));
    let client = RtdeClient::<State>::connect(
        cfg(&fake.addr),
        &[InputSpec::of::<Cmd>(), InputSpec::of::<Watchdog>()],
    )
    .await
    .unwrap();
    assert_eq!(client.protocol(), ProtocolVersion::V2);
    assert_eq!(client.controller_version().unwrap().major, 5);
    assert_eq!(fake.state.lock().unwrap().frequency, Some(250.0));
    assert_eq!(fake.state.lock().unwrap().version_requests, vec![2]);
    let s = client.wait_newer(0, Duration::from_secs(2)).await.unwrap();
    assert_eq!(s.data.actual_q, [0.1, -1.2, 1.3, 0.0, 1.57, -0.5]);
    assert_eq!(s.data.robot_mode, 7);
    let s2 = client
        .wait_newer(s.seq, Duration::from_secs(2))
        .await
        .unwrap();
    assert!(s2.data.timestamp > s.data.timestamp);

    let mut cmd = client.input::<Cmd>().unwrap();
    let mut wd = client.input::<Watchdog>().unwrap();
    cmd.send(&Cmd { id: 42, x: 0.25 }).await.unwrap();
    wd.send(&Watchdog { tick: 9 }).await.unwrap();
    // the fake echoes input_int_register_24 back as an output
    let mut seq = s2.seq;
    let t0 = std::time::Instant::now();
    loop {
        let s = client
            .wait_newer(seq, Duration::from_secs(2))
            .await
            .unwrap();
        seq = s.seq;
        if s.data.echo == 42 {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(2));
    }
    {
        let st = fake.state.lock().unwrap();
        assert_eq!(st.inputs["input_double_register_24"], Value::Double(0.25));
        assert_eq!(st.inputs["input_int_register_25"], Value::Int32(9));
    }
    // pause / start
    client.pause().await.unwrap();
    assert_eq!(fake.state.lock().unwrap().pauses, 1);
    client.start().await.unwrap();
    let s = client.latest();
    client
        .wait_newer(s.seq, Duration::from_secs(2))
        .await
        .unwrap();

    // an input recipe not declared at connect
    drivers::rtde_recipe! { struct Other { a: i32 = "input_int_register_30" } }
    assert!(matches!(
        client.input::<Other>(),
        Err(RtdeError::UnknownInputRecipe(_))
    ));
    client.close().await;
}

#[tokio::test]
async fn falls_back_to_v1() {
    let fake = start(
        FakeConfig {
            max_protocol: 1,
            text_on_start: Some("hello from v1".into()),
            ..Default::default()
        },
        "127.0.0.22",
    )
    .await;
    let client = RtdeClient::<State>::connect(cfg(&fake.addr), &[InputSpec::of::<Cmd>()])
        .await
        .unwrap();
    assert_eq!(client.protocol(), ProtocolVersion::V1);
    assert_eq!(fake.state.lock().unwrap().version_requests, vec![2, 1]);
    // v1 setup outputs carry no frequency
    assert_eq!(fake.state.lock().unwrap().frequency, None);
    let s = client.wait_newer(0, Duration::from_secs(2)).await.unwrap();
    client
        .wait_newer(s.seq, Duration::from_secs(2))
        .await
        .unwrap();
    let mut cmd = client.input::<Cmd>().unwrap();
    cmd.send(&Cmd { id: 5, x: 1.0 }).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(
        fake.state.lock().unwrap().inputs["input_int_register_24"],
        Value::Int32(5)
    );
    assert!(client.stats().text_messages >= 1);
}

#[tokio::test]
async fn refused_version_not_found_in_use_are_clear_errors() {
    let fake = start(
        FakeConfig {
            max_protocol: 0,
            ..Default::default()
        },
        "127.0.0.23",
    )
    .await;
    let e = RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .err()
        .unwrap();
    assert!(
        matches!(&e, RtdeError::VersionRefused { asked } if asked == &vec![2, 1]),
        "{e}"
    );

    let fake = start(
        FakeConfig {
            not_found: vec!["actual_q".into()],
            ..Default::default()
        },
        "127.0.0.23",
    )
    .await;
    let e = RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .err()
        .unwrap();
    assert!(
        matches!(&e, RtdeError::NotFound { direction: Direction::Output, names } if names == &vec!["actual_q".to_string()]),
        "{e}"
    );
    assert!(e.to_string().contains("actual_q"));

    let fake = start(
        FakeConfig {
            in_use: vec!["input_double_register_24".into()],
            ..Default::default()
        },
        "127.0.0.23",
    )
    .await;
    let e = RtdeClient::<State>::connect(cfg(&fake.addr), &[InputSpec::of::<Cmd>()])
        .await
        .err()
        .unwrap();
    assert!(
        matches!(&e, RtdeError::InUse { names } if names == &vec!["input_double_register_24".to_string()]),
        "{e}"
    );

    // frequency above the CB3 limit
    let fake = start(
        FakeConfig {
            controller: drivers::ur::rtde::ControllerVersion {
                major: 3,
                minor: 15,
                bugfix: 0,
                build: 0,
            },
            ..Default::default()
        },
        "127.0.0.23",
    )
    .await;
    let e = RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .err()
        .unwrap();
    assert!(matches!(e, RtdeError::Frequency { max, .. } if max == 125.0));

    // nothing listening
    let mut c = cfg("127.0.0.23:1");
    c.connect_timeout = Duration::from_millis(300);
    let e = RtdeClient::<State>::connect(c, &[]).await.err().unwrap();
    assert!(
        matches!(e, RtdeError::Connect { .. } | RtdeError::Timeout(..)),
        "{e}"
    );
}

async fn wait_link(
    rx: &mut tokio::sync::watch::Receiver<LinkState>,
    f: impl Fn(&LinkState) -> bool,
) -> LinkState {
    tokio::time::timeout(Duration::from_secs(5), rx.wait_for(|s| f(s)))
        .await
        .expect("link state in time")
        .unwrap()
        .clone()
}

#[tokio::test]
async fn reconnects_after_drop_and_resends_recipes() {
    let fake = start(
        FakeConfig {
            drop_after: Some(20),
            drops: 2,
            ..Default::default()
        },
        "127.0.0.24",
    )
    .await;
    let client = RtdeClient::<State>::connect(cfg(&fake.addr), &[InputSpec::of::<Cmd>()])
        .await
        .unwrap();
    let mut link = client.link();
    wait_link(&mut link, |s| matches!(s, LinkState::Reconnecting { .. })).await;
    let mut cmd = client.input::<Cmd>().unwrap();
    // eventually connected again, after two drops
    let t0 = std::time::Instant::now();
    while client.stats().reconnects < 2 {
        assert!(t0.elapsed() < Duration::from_secs(5), "no reconnect");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    wait_link(&mut link, |s| matches!(s, LinkState::Connected { .. })).await;
    let before = client.latest().seq;
    let s = client
        .wait_newer(before + 25, Duration::from_secs(3))
        .await
        .unwrap();
    assert!(s.seq > 40);
    {
        let st = fake.state.lock().unwrap();
        assert_eq!(st.connections, 3);
        assert_eq!(st.output_setups, 3);
        assert_eq!(st.input_setups, 3);
    }
    cmd.send(&Cmd { id: 77, x: 0.0 }).await.unwrap();
    tokio::time::sleep(Duration::from_millis(50)).await;
    assert_eq!(
        fake.state.lock().unwrap().inputs["input_int_register_24"],
        Value::Int32(77)
    );
}

#[tokio::test]
async fn malformed_package_and_stall_cause_reconnect() {
    let fake = start(
        FakeConfig {
            malformed_after: Some(5),
            ..Default::default()
        },
        "127.0.0.25",
    )
    .await;
    let client = RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .unwrap();
    let mut link = client.link();
    let s = wait_link(&mut link, |s| matches!(s, LinkState::Reconnecting { .. })).await;
    let LinkState::Reconnecting { error, .. } = s else {
        unreachable!()
    };
    assert!(error.contains("malformed"), "{error}");
    wait_link(&mut link, |s| matches!(s, LinkState::Connected { .. })).await;
    assert_eq!(client.stats().reconnects, 1);

    let fake = start(
        FakeConfig {
            stall_after: Some(5),
            ..Default::default()
        },
        "127.0.0.25",
    )
    .await;
    let client = RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .unwrap();
    let mut link = client.link();
    let s = wait_link(&mut link, |s| matches!(s, LinkState::Reconnecting { .. })).await;
    assert!(format!("{s:?}").contains("timed out"), "{s:?}");
    wait_link(&mut link, |s| matches!(s, LinkState::Connected { .. })).await;
}

#[tokio::test]
async fn gives_up_when_server_is_gone_for_good() {
    let fake = start(
        FakeConfig {
            drop_after: Some(3),
            drops: 100,
            accept_limit: Some(1),
            ..Default::default()
        },
        "127.0.0.26",
    )
    .await;
    let mut c = cfg(&fake.addr);
    c.reconnect.max_attempts = Some(3);
    c.reconnect.max = Duration::from_millis(40);
    let client = RtdeClient::<State>::connect(c, &[InputSpec::of::<Cmd>()])
        .await
        .unwrap();
    let mut cmd = client.input::<Cmd>().unwrap();
    let mut link = client.link();
    let s = wait_link(&mut link, |s| matches!(s, LinkState::Closed { .. })).await;
    assert!(format!("{s:?}").contains("gave up after 3"), "{s:?}");
    assert!(!client.is_connected());
    assert!(matches!(
        cmd.send(&Cmd { id: 1, x: 0.0 }).await,
        Err(RtdeError::Disconnected)
    ));
    // the listener is gone: a fresh connect fails with a clear error
    assert!(RtdeClient::<State>::connect(cfg(&fake.addr), &[])
        .await
        .is_err());
}
