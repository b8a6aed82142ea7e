//! URScript interpreter tests against a scripted host (no robot): control flow, scopes,
//! threads, keyword arguments, runtime errors with line numbers.

use sim::controller::script::{parse, Host, Interpreter, Outcome, Status, Value, Wait};

#[derive(Default)]
struct MockHost {
    cycle: u64,
    log: Vec<String>,
    moves: Vec<Vec<(Option<String>, Value)>>,
    motion_until: u64,
    motion_id: u64,
}

impl Host for MockHost {
    fn call(
        &mut self,
        _t: usize,
        name: &str,
        args: &[(Option<String>, Value)],
        _line: u32,
    ) -> Result<Option<Outcome>, String> {
        Ok(Some(match name {
            "textmsg" => {
                self.log.push(
                    args.iter()
                        .map(|(_, v)| v.to_string())
                        .collect::<Vec<_>>()
                        .join(""),
                );
                Outcome::Value(Value::None)
            }
            "sync" => Outcome::Block(Wait::Cycle(self.cycle + 1)),
            "sleep" => Outcome::Block(Wait::Cycle(
                self.cycle + (args[0].1.as_f64()? / 0.002).round() as u64,
            )),
            "movej" => {
                self.moves.push(args.to_vec());
                self.motion_id += 1;
                self.motion_until = self.cycle + 10;
                Outcome::Block(Wait::Motion(self.motion_id))
            }
            "cycle" => Outcome::Value(Value::Int(self.cycle as i64)),
            _ => return Ok(None),
        }))
    }
    fn wait_done(&mut self, w: Wait) -> bool {
        match w {
            Wait::Cycle(c) => self.cycle >= c,
            Wait::Motion(_) => self.cycle >= self.motion_until,
            _ => true,
        }
    }
}

/// Runs until the program ends (or `max` cycles); returns the final status and host.
fn run(src: &str, max: u64) -> (Status, MockHost, Interpreter) {
    let prog = parse(src).unwrap_or_else(|e| panic!("{e}"));
    let mut it = Interpreter::new(&prog).unwrap();
    let mut h = MockHost::default();
    for _ in 0..max {
        h.cycle += 1;
        let s = it.tick(&mut h).clone();
        if s != Status::Running {
            return (s, h, it);
        }
    }
    (it.status().clone(), h, it)
}

#[test]
fn arithmetic_control_flow_and_functions() {
    let src = r#"
def prog():
  def fact(n):
    if n <= 1:
      return 1
    end
    return n * fact(n - 1)
  end
  def scaled(x, k=2.0):
    return x * k
  end
  total = 0
  i = 0
  while True:
    i = i + 1
    if i % 2 == 0:
      continue
    elif i > 9:
      break
    end
    total = total + i
  end
  textmsg("total=", total)
  textmsg(fact(5))
  textmsg(scaled(3), " ", scaled(k=0.5, x=4))
  textmsg(7 / 2, " ", 6 / 3, " ", 7 % 3, " ", -2 ** 1 == -2)
end
"#;
    // `**` is not URScript: expect a syntax error on line 25 instead
    let e = parse(src).unwrap_err();
    assert_eq!(e.line, 26, "{e}");
    let src = src.replace(" -2 ** 1 == -2", " not (1 > 2) and True");
    let (st, h, _) = run(&src, 100);
    assert_eq!(st, Status::Finished);
    assert_eq!(h.log, vec!["total=25", "120", "6.0 2.0", "3.5 2 1 True"]);
}

#[test]
fn globals_locals_and_lists() {
    let src = r#"
def prog():
  counter = 0
  def bump():
    global counter
    counter = counter + 1
    tmp = 5
  end
  def shadow():
    local counter = 100
    return counter
  end
  def free():
    counter = counter + 10
  end
  bump()
  bump()
  s = shadow()
  free()
  l = [1, 2.5, [3, 4]]
  l[0] = 10
  pp = p[0.1, 0.2, 0.3, 0, 0, 0]
  pp[2] = 0.5
  textmsg(counter, " ", s, " ", l, " ", pp[2], " ", get_list_length(l), " ", l[2][1])
end
"#;
    let (st, h, it) = run(src, 100);
    assert_eq!(st, Status::Finished, "{:?}", h.log);
    assert_eq!(h.log, vec!["12 100 [10, 2.5, [3, 4]] 0.5 3 4"]);
    // a free variable assigned in a function binds to the existing global
    assert_eq!(it.global("counter"), Some(&Value::Int(12)));
    assert_eq!(it.global("tmp"), None);
}

#[test]
fn threads_run_join_and_sync() {
    let src = r#"
def prog():
  global ticks = 0
  thread counter():
    global ticks
    while ticks < 5:
      ticks = ticks + 1
      sync()
    end
  end
  t = run counter()
  join t
  textmsg("ticks ", ticks, " at ", cycle())
  sleep(0.02)
  textmsg("slept until ", cycle())
end
"#;
    let (st, h, _) = run(src, 1000);
    assert_eq!(st, Status::Finished);
    // the thread increments once per cycle (cycles 1..5) and ends in cycle 6; the main
    // thread is scheduled before it, so it sees the end in cycle 7
    assert_eq!(h.log[0], "ticks 5 at 7");
    assert_eq!(h.log[1], "slept until 17");
}

#[test]
fn motion_blocks_the_calling_thread_and_keywords_pass_through() {
    let src = "movej([0, -1.57, 1.57, 0, 0, 0], a=1.2, v=0.5)\ntextmsg(cycle())\n";
    let (st, h, _) = run(src, 100);
    assert_eq!(st, Status::Finished);
    assert_eq!(h.moves.len(), 1);
    assert_eq!(h.moves[0][1], (Some("a".to_string()), Value::Float(1.2)));
    assert_eq!(h.log, vec!["11"]);
}

#[test]
fn runtime_errors_name_the_line() {
    let cases = [
        (
            "def p():\n  x = 1\n  y = x + undefined_var\nend\n",
            3,
            "undefined_var",
        ),
        (
            "def p():\n  l = [1, 2]\n\n  l[5] = 1\nend\n",
            4,
            "out of range",
        ),
        ("def p():\n  x = 1 / 0\nend\n", 2, "division by zero"),
        (
            "def p():\n  socket_open(\"1.2.3.4\", 5)\nend\n",
            2,
            "socket_open",
        ),
        (
            "def p():\n  def f():\n    sync()\n    return 1\n  end\n  x = 1 + f()\nend\n",
            3,
            "must be called as a statement",
        ),
        (
            "def p():\n  if 3:\n  end\n  if \"s\":\n  end\nend\n",
            4,
            "boolean",
        ),
        ("def p():\n  pose_inv(nope=1)\nend\n", 2, "no parameter"),
    ];
    for (src, line, needle) in cases {
        let (st, _, _) = run(src, 50);
        match st {
            Status::Error(e) => {
                assert_eq!(e.line, line, "{src}: {e}");
                assert!(e.message.contains(needle), "{src}: {e}");
            }
            other => panic!("{src}: expected an error, got {other:?}"),
        }
    }
}

#[test]
fn halt_stops_the_program() {
    let (st, h, _) = run("textmsg(1)\nhalt\ntextmsg(2)\n", 10);
    assert_eq!(st, Status::Halted);
    assert_eq!(h.log, vec!["1"]);
}

#[test]
fn busy_loop_is_preempted_not_hung() {
    let src =
        "def p():\n  i = 0\n  while i < 300000:\n    i = i + 1\n  end\n  textmsg(cycle())\nend\n";
    let (st, h, _) = run(src, 100);
    assert_eq!(st, Status::Finished);
    // 100 000 statements per cycle → spread over several cycles
    let c: u64 = h.log[0].parse().unwrap();
    assert!((4..=10).contains(&c), "{c}");
}
