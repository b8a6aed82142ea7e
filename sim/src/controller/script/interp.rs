//! The URScript evaluator: a resumable, cycle-stepped interpreter.
//!
//! The controller calls [`Interpreter::tick`] once per control cycle (2 ms). Each script
//! thread runs until it blocks (a motion, `sleep`, `sync()`, `join`), finishes, or uses up
//! its per-cycle statement budget. Calls that block are statements, so a thread's state is
//! an explicit stack of frames and resumes exactly where it stopped. A user function called
//! inside an expression runs to completion at once; it may not block.

use super::ast::*;
use super::builtins;
use super::value::Value;
use std::collections::{HashMap, HashSet};
use std::rc::Rc;

/// What a blocked thread waits for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wait {
    /// Runnable.
    None,
    /// Until the controller cycle counter reaches this value (`sleep`, `sync`, `servoj`).
    Cycle(u64),
    /// Until the motion with this id has finished (`movej`, `movel`, `stopj`, …).
    Motion(u64),
    /// Until the motion with this id is the one being executed (a move with a blend radius:
    /// the program runs one move ahead so that the next move can be blended in).
    MotionStarted(u64),
    /// Until the script thread with this id has finished (`join`).
    Thread(usize),
}

/// The result of a host function.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Value(Value),
    /// The calling thread waits; the call's value is `None`.
    Block(Wait),
}

/// The robot side of the interpreter: every function that is neither defined by the
/// script nor a pure builtin goes here.
pub trait Host {
    /// `Ok(None)`: no such function.
    fn call(
        &mut self,
        thread: usize,
        name: &str,
        args: &[(Option<String>, Value)],
        line: u32,
    ) -> Result<Option<Outcome>, String>;
    /// Whether `wait` (a `Cycle` or `Motion` wait) is over.
    fn wait_done(&mut self, wait: Wait) -> bool;
    /// A thread finished or was killed: release what it owns (e.g. motion control).
    fn thread_ended(&mut self, _thread: usize) {}
}

/// A runtime error: line and message, reported like the controller does.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("runtime error on line {line}: {message}")]
pub struct RuntimeError {
    pub line: u32,
    pub message: String,
}

/// State of the whole program after a tick.
#[derive(Clone, Debug, PartialEq)]
pub enum Status {
    /// Threads remain (running or blocked).
    Running,
    /// The main thread has finished normally.
    Finished,
    /// `halt` was executed.
    Halted,
    Error(RuntimeError),
}

#[derive(Debug)]
enum RetTarget {
    Discard,
    Assign(Target),
}

#[derive(Debug)]
enum FrameKind {
    Block,
    Loop,
    Func {
        locals: HashMap<String, Value>,
        declared_global: HashSet<String>,
        /// The main program's scope is the global scope.
        is_main: bool,
        ret: RetTarget,
    },
}

#[derive(Debug)]
struct Frame {
    block: Block,
    pc: usize,
    kind: FrameKind,
}

#[derive(Debug)]
struct ScriptThread {
    name: String,
    frames: Vec<Frame>,
    wait: Wait,
    done: bool,
}

/// Control flow out of a statement.
enum Flow {
    Next,
    Block,
    Halt,
}

/// A loaded program and the state of its threads.
pub struct Interpreter {
    funcs: HashMap<String, Rc<FuncDef>>,
    globals: HashMap<String, Value>,
    threads: Vec<ScriptThread>,
    /// Statements one thread may run in one cycle before it is preempted.
    pub budget: u32,
    /// Line now executed by the main thread (for `script_control_line`).
    pub current_line: u32,
    status: Status,
    main_name: String,
}

fn rt<T>(line: u32, message: impl Into<String>) -> Result<T, RuntimeError> {
    Err(RuntimeError {
        line,
        message: message.into(),
    })
}

fn collect_defs(block: &Block, out: &mut HashMap<String, Rc<FuncDef>>) -> Result<(), RuntimeError> {
    for s in block.iter() {
        if let StmtKind::Def(f) = &s.kind {
            if out.insert(f.name.clone(), f.clone()).is_some() {
                return rt(f.line, format!("'{}' is defined twice", f.name));
            }
            collect_defs(&f.body, out)?;
        }
    }
    Ok(())
}

impl Interpreter {
    /// Prepares `program` to run. The entry point: the top-level statements if there are any
    /// besides definitions, otherwise the first top-level `def`/`sec`.
    pub fn new(program: &Program) -> Result<Interpreter, RuntimeError> {
        let mut funcs = HashMap::new();
        collect_defs(&program.body, &mut funcs)?;
        let has_statements = program
            .body
            .iter()
            .any(|s| !matches!(s.kind, StmtKind::Def(_)));
        let (main_block, main_name) = if has_statements {
            (program.body.clone(), "<script>".to_string())
        } else {
            match program.body.iter().find_map(|s| match &s.kind {
                StmtKind::Def(f) if f.kind != FuncKind::Thread => Some(f.clone()),
                _ => None,
            }) {
                Some(f) => {
                    if !f.params.is_empty() {
                        return rt(
                            f.line,
                            format!("program '{}' must take no parameters", f.name),
                        );
                    }
                    (f.body.clone(), f.name.clone())
                }
                None => (Rc::new(Vec::new()), "<empty>".to_string()),
            }
        };
        let main = ScriptThread {
            name: main_name.clone(),
            frames: vec![Frame {
                block: main_block,
                pc: 0,
                kind: FrameKind::Func {
                    locals: HashMap::new(),
                    declared_global: HashSet::new(),
                    is_main: true,
                    ret: RetTarget::Discard,
                },
            }],
            wait: Wait::None,
            done: false,
        };
        Ok(Interpreter {
            funcs,
            globals: HashMap::new(),
            threads: vec![main],
            budget: 100_000,
            current_line: 0,
            status: Status::Running,
            main_name,
        })
    }

    /// Name of the program (the main `def`).
    pub fn name(&self) -> &str {
        &self.main_name
    }

    pub fn status(&self) -> &Status {
        &self.status
    }

    /// A global variable's value.
    pub fn global(&self, name: &str) -> Option<&Value> {
        self.globals.get(name)
    }

    /// Runs every thread for one cycle.
    pub fn tick(&mut self, host: &mut dyn Host) -> &Status {
        if self.status != Status::Running {
            return &self.status;
        }
        let mut i = 0;
        while i < self.threads.len() {
            if !self.threads[i].done {
                match self.run_thread(i, host) {
                    Ok(Flow::Halt) => {
                        self.status = Status::Halted;
                        self.end_all(host);
                        return &self.status;
                    }
                    Ok(_) => {}
                    Err(e) => {
                        self.status = Status::Error(e);
                        self.end_all(host);
                        return &self.status;
                    }
                }
            }
            i += 1;
        }
        if self.threads[0].done {
            self.status = Status::Finished;
            self.end_all(host);
        }
        &self.status
    }

    /// Stops every thread (program stop).
    pub fn end_all(&mut self, host: &mut dyn Host) {
        for (i, t) in self.threads.iter_mut().enumerate() {
            if !t.done {
                t.done = true;
                t.frames.clear();
                host.thread_ended(i);
            }
        }
    }

    fn finish_thread(&mut self, tid: usize, host: &mut dyn Host) {
        let t = &mut self.threads[tid];
        t.done = true;
        t.frames.clear();
        host.thread_ended(tid);
    }

    fn run_thread(&mut self, tid: usize, host: &mut dyn Host) -> Result<Flow, RuntimeError> {
        // resume check
        let w = self.threads[tid].wait;
        let ready = match w {
            Wait::None => true,
            Wait::Thread(o) => self.threads.get(o).is_none_or(|t| t.done),
            other => host.wait_done(other),
        };
        if !ready {
            return Ok(Flow::Block);
        }
        self.threads[tid].wait = Wait::None;
        let mut budget = self.budget;
        loop {
            if budget == 0 {
                return Ok(Flow::Block); // preempted; runnable next cycle
            }
            budget -= 1;
            let Some(frame) = self.threads[tid].frames.last() else {
                self.finish_thread(tid, host);
                return Ok(Flow::Next);
            };
            if frame.pc >= frame.block.len() {
                let f = self.threads[tid].frames.pop().expect("frame");
                if let FrameKind::Func { ret, .. } = f.kind {
                    self.deliver(tid, ret, Value::None, 0)?;
                }
                if self.threads[tid].frames.is_empty() {
                    self.finish_thread(tid, host);
                    return Ok(Flow::Next);
                }
                continue;
            }
            let block = frame.block.clone();
            let stmt = &block[frame.pc];
            if tid == 0 {
                self.current_line = stmt.line;
            }
            match self.exec(tid, stmt, host)? {
                Flow::Next => {}
                Flow::Block => return Ok(Flow::Block),
                Flow::Halt => return Ok(Flow::Halt),
            }
        }
    }

    fn advance(&mut self, tid: usize) {
        if let Some(f) = self.threads[tid].frames.last_mut() {
            f.pc += 1;
        }
    }

    fn func_frame(&self, tid: usize) -> Option<&Frame> {
        self.threads[tid]
            .frames
            .iter()
            .rev()
            .find(|f| matches!(f.kind, FrameKind::Func { .. }))
    }

    fn func_frame_mut(frames: &mut [Frame]) -> Option<&mut Frame> {
        frames
            .iter_mut()
            .rev()
            .find(|f| matches!(f.kind, FrameKind::Func { .. }))
    }

    fn lookup(&self, tid: usize, name: &str, line: u32) -> Result<Value, RuntimeError> {
        if let Some(Frame {
            kind:
                FrameKind::Func {
                    locals,
                    is_main: false,
                    declared_global,
                    ..
                },
            ..
        }) = self.func_frame(tid)
        {
            if !declared_global.contains(name) {
                if let Some(v) = locals.get(name) {
                    return Ok(v.clone());
                }
            }
        }
        match self.globals.get(name) {
            Some(v) => Ok(v.clone()),
            None => rt(line, format!("variable '{name}' is not defined")),
        }
    }

    fn store(&mut self, tid: usize, name: &str, v: Value, force_local: bool) {
        let frames = &mut self.threads[tid].frames;
        if let Some(Frame {
            kind:
                FrameKind::Func {
                    locals,
                    is_main: false,
                    declared_global,
                    ..
                },
            ..
        }) = Self::func_frame_mut(frames)
        {
            // URScript scoping: `local` forces a local; a free variable binds to an existing
            // local, else to an existing global, else becomes a new local.
            if force_local
                || (!declared_global.contains(name)
                    && (locals.contains_key(name) || !self.globals.contains_key(name)))
            {
                locals.insert(name.to_string(), v);
                return;
            }
        }
        self.globals.insert(name.to_string(), v);
    }

    fn assign(
        &mut self,
        tid: usize,
        target: &Target,
        v: Value,
        line: u32,
    ) -> Result<(), RuntimeError> {
        match target {
            Target::Var(n) => {
                self.store(tid, n, v, false);
                Ok(())
            }
            Target::Index(n, idx) => {
                let i = self
                    .eval(tid, idx, line)?
                    .as_i64()
                    .map_err(|m| RuntimeError { line, message: m })?;
                let mut cur = self.lookup(tid, n, line)?;
                match &mut cur {
                    Value::List(items) => {
                        if i < 0 || i as usize >= items.len() {
                            return rt(
                                line,
                                format!(
                                    "index {i} out of range for '{n}' (length {})",
                                    items.len()
                                ),
                            );
                        }
                        items[i as usize] = v;
                    }
                    Value::Pose(p) => {
                        if !(0..6).contains(&i) {
                            return rt(line, format!("index {i} out of range for pose '{n}'"));
                        }
                        p[i as usize] =
                            v.as_f64().map_err(|m| RuntimeError { line, message: m })?;
                    }
                    other => {
                        return rt(
                            line,
                            format!("'{n}' is a {}, not a list", other.type_name()),
                        )
                    }
                }
                self.store(tid, n, cur, false);
                Ok(())
            }
        }
    }

    fn deliver(
        &mut self,
        tid: usize,
        ret: RetTarget,
        v: Value,
        line: u32,
    ) -> Result<(), RuntimeError> {
        match ret {
            RetTarget::Discard => Ok(()),
            RetTarget::Assign(t) => self.assign(tid, &t, v, line),
        }
    }

    fn eval_args(
        &mut self,
        tid: usize,
        args: &[Arg],
        line: u32,
        host: &mut dyn Host,
    ) -> Result<Vec<(Option<String>, Value)>, RuntimeError> {
        let mut out = Vec::with_capacity(args.len());
        for a in args {
            out.push((
                a.name.clone(),
                self.eval_with(tid, &a.value, line, &mut *host)?,
            ));
        }
        Ok(out)
    }

    /// A frame for calling user function `f` with `args`.
    fn call_frame(
        &mut self,
        tid: usize,
        f: &Rc<FuncDef>,
        args: &[Arg],
        line: u32,
        ret: RetTarget,
        host: &mut dyn Host,
    ) -> Result<Frame, RuntimeError> {
        if f.kind == FuncKind::Thread {
            return rt(
                line,
                format!("'{}' is a thread: start it with 'run {}()'", f.name, f.name),
            );
        }
        let vals = self.eval_args(tid, args, line, &mut *host)?;
        let names: Vec<&str> = f.params.iter().map(|(n, _)| n.as_str()).collect();
        let bound = builtins::bind(&f.name, &names, 0, &vals)
            .map_err(|m| RuntimeError { line, message: m })?;
        let mut locals = HashMap::new();
        for (i, (pname, default)) in f.params.iter().enumerate() {
            let v = match &bound[i] {
                Some(v) => v.clone(),
                None => match default {
                    Some(d) => self.eval_with(tid, d, line, &mut *host)?,
                    None => return rt(line, format!("{}(): missing argument '{pname}'", f.name)),
                },
            };
            locals.insert(pname.clone(), v);
        }
        Ok(Frame {
            block: f.body.clone(),
            pc: 0,
            kind: FrameKind::Func {
                locals,
                declared_global: HashSet::new(),
                is_main: false,
                ret,
            },
        })
    }

    /// Statement-level call: a user function pushes a frame; a host function may block.
    fn exec_call(
        &mut self,
        tid: usize,
        name: &str,
        args: &[Arg],
        line: u32,
        ret: RetTarget,
        host: &mut dyn Host,
    ) -> Result<Flow, RuntimeError> {
        if let Some(f) = self.funcs.get(name).cloned() {
            let frame = self.call_frame(tid, &f, args, line, ret, &mut *host)?;
            self.advance(tid);
            self.threads[tid].frames.push(frame);
            if self.threads[tid].frames.len() > 1000 {
                return rt(line, "call stack too deep (more than 1000 frames)");
            }
            return Ok(Flow::Next);
        }
        let vals = self.eval_args(tid, args, line, &mut *host)?;
        self.advance(tid);
        match self.call_builtin(tid, name, &vals, line, host)? {
            Outcome::Value(v) => {
                self.deliver(tid, ret, v, line)?;
                Ok(Flow::Next)
            }
            Outcome::Block(w) => {
                self.deliver(tid, ret, Value::None, line)?;
                self.threads[tid].wait = w;
                Ok(Flow::Block)
            }
        }
    }

    fn call_builtin(
        &mut self,
        tid: usize,
        name: &str,
        vals: &[(Option<String>, Value)],
        line: u32,
        host: &mut dyn Host,
    ) -> Result<Outcome, RuntimeError> {
        let e = |m: String| RuntimeError { line, message: m };
        if let Some(v) = builtins::call_pure(name, vals).map_err(e)? {
            return Ok(Outcome::Value(v));
        }
        match host.call(tid, name, vals, line).map_err(e)? {
            Some(o) => Ok(o),
            None => rt(
                line,
                format!("function '{name}' is not defined or not supported"),
            ),
        }
    }

    fn exec(&mut self, tid: usize, stmt: &Stmt, host: &mut dyn Host) -> Result<Flow, RuntimeError> {
        let line = stmt.line;
        match &stmt.kind {
            StmtKind::Expr(Expr::Call { name, args }) => {
                return self.exec_call(tid, name, args, line, RetTarget::Discard, host)
            }
            StmtKind::Assign {
                target,
                value: Expr::Call { name, args },
            } => {
                return self.exec_call(
                    tid,
                    name,
                    args,
                    line,
                    RetTarget::Assign(target.clone()),
                    host,
                )
            }
            StmtKind::Expr(e) => {
                self.eval_host(tid, e, line, host)?;
            }
            StmtKind::Assign { target, value } => {
                let v = self.eval_host(tid, value, line, host)?;
                self.assign(tid, target, v, line)?;
            }
            StmtKind::Global { name, value } => {
                if let Some(Frame {
                    kind:
                        FrameKind::Func {
                            declared_global,
                            is_main: false,
                            ..
                        },
                    ..
                }) = Self::func_frame_mut(&mut self.threads[tid].frames)
                {
                    declared_global.insert(name.clone());
                }
                match value {
                    Some(e) => {
                        let v = self.eval_host(tid, e, line, host)?;
                        self.globals.insert(name.clone(), v);
                    }
                    None => {
                        self.globals.entry(name.clone()).or_insert(Value::None);
                    }
                }
            }
            StmtKind::Local { name, value } => {
                let v = self.eval_host(tid, value, line, host)?;
                self.store(tid, name, v, true);
            }
            StmtKind::If {
                branches,
                otherwise,
            } => {
                let mut chosen = None;
                for (cond, block) in branches {
                    let c = self.eval_host(tid, cond, line, host)?;
                    if c.truthy().map_err(|m| RuntimeError {
                        line,
                        message: format!("if: {m}"),
                    })? {
                        chosen = Some(block.clone());
                        break;
                    }
                }
                self.advance(tid);
                if let Some(b) = chosen.or_else(|| otherwise.clone()) {
                    self.threads[tid].frames.push(Frame {
                        block: b,
                        pc: 0,
                        kind: FrameKind::Block,
                    });
                }
                return Ok(Flow::Next);
            }
            StmtKind::While { cond, body } => {
                let c = self.eval_host(tid, cond, line, host)?;
                if c.truthy().map_err(|m| RuntimeError {
                    line,
                    message: format!("while: {m}"),
                })? {
                    self.threads[tid].frames.push(Frame {
                        block: body.clone(),
                        pc: 0,
                        kind: FrameKind::Loop,
                    });
                } else {
                    self.advance(tid);
                }
                return Ok(Flow::Next);
            }
            StmtKind::Return(e) => {
                let v = match e {
                    Some(e) => self.eval_host(tid, e, line, host)?,
                    None => Value::None,
                };
                while let Some(f) = self.threads[tid].frames.pop() {
                    if let FrameKind::Func { ret, .. } = f.kind {
                        self.deliver(tid, ret, v, line)?;
                        break;
                    }
                }
                return Ok(Flow::Next);
            }
            StmtKind::Break | StmtKind::Continue => {
                let is_break = matches!(stmt.kind, StmtKind::Break);
                let frames = &mut self.threads[tid].frames;
                let Some(pos) = frames
                    .iter()
                    .rposition(|f| !matches!(f.kind, FrameKind::Block))
                else {
                    return rt(line, "break/continue outside a loop");
                };
                if !matches!(frames[pos].kind, FrameKind::Loop) {
                    return rt(line, "break/continue outside a loop");
                }
                frames.truncate(pos);
                if is_break {
                    self.advance(tid);
                }
                return Ok(Flow::Next);
            }
            StmtKind::Halt => return Ok(Flow::Halt),
            StmtKind::Join(e) => {
                let v = self.eval_host(tid, e, line, host)?;
                let Value::Thread(other) = v else {
                    return rt(
                        line,
                        format!("join expects a thread handle, got {}", v.type_name()),
                    );
                };
                self.advance(tid);
                if !self.threads[other].done {
                    self.threads[tid].wait = Wait::Thread(other);
                    return Ok(Flow::Block);
                }
                return Ok(Flow::Next);
            }
            StmtKind::Kill(e) => {
                let v = self.eval_host(tid, e, line, host)?;
                let Value::Thread(other) = v else {
                    return rt(
                        line,
                        format!("kill expects a thread handle, got {}", v.type_name()),
                    );
                };
                self.advance(tid);
                if other == 0 {
                    return rt(line, "cannot kill the main program");
                }
                if !self.threads[other].done {
                    self.finish_thread(other, host);
                }
                return Ok(Flow::Next);
            }
            StmtKind::Def(_) => {}
        }
        self.advance(tid);
        Ok(Flow::Next)
    }

    /// Evaluates an expression; user functions inside run to completion immediately.
    fn eval_host(
        &mut self,
        tid: usize,
        e: &Expr,
        line: u32,
        host: &mut dyn Host,
    ) -> Result<Value, RuntimeError> {
        self.eval_with(tid, e, line, host)
    }

    fn eval(&mut self, tid: usize, e: &Expr, line: u32) -> Result<Value, RuntimeError> {
        self.eval_with(tid, e, line, &mut NoHost)
    }

    fn eval_with(
        &mut self,
        tid: usize,
        e: &Expr,
        line: u32,
        host: &mut dyn Host,
    ) -> Result<Value, RuntimeError> {
        let err = |m: String| RuntimeError { line, message: m };
        Ok(match e {
            Expr::Int(i) => Value::Int(*i),
            Expr::Float(x) => Value::Float(*x),
            Expr::Bool(b) => Value::Bool(*b),
            Expr::Str(s) => Value::Str(s.clone()),
            Expr::Var(n) => self.lookup(tid, n, line)?,
            Expr::List(items) => {
                let mut out = Vec::with_capacity(items.len());
                for it in items {
                    out.push(self.eval_with(tid, it, line, &mut *host)?);
                }
                Value::List(out)
            }
            Expr::Pose(items) => {
                let mut p = [0.0; 6];
                for (o, it) in p.iter_mut().zip(items) {
                    *o = self
                        .eval_with(tid, it, line, &mut *host)?
                        .as_f64()
                        .map_err(err)?;
                }
                Value::Pose(p)
            }
            Expr::Index(base, idx) => {
                let b = self.eval_with(tid, base, line, &mut *host)?;
                let i = self
                    .eval_with(tid, idx, line, &mut *host)?
                    .as_i64()
                    .map_err(err)?;
                match b {
                    Value::List(items) => {
                        match usize::try_from(i).ok().and_then(|i| items.get(i)) {
                            Some(v) => v.clone(),
                            None => {
                                return rt(
                                    line,
                                    format!("index {i} out of range (length {})", items.len()),
                                )
                            }
                        }
                    }
                    Value::Pose(p) => match usize::try_from(i).ok().and_then(|i| p.get(i)) {
                        Some(v) => Value::Float(*v),
                        None => return rt(line, format!("index {i} out of range for a pose")),
                    },
                    other => return rt(line, format!("cannot index a {}", other.type_name())),
                }
            }
            Expr::Unary(op, x) => {
                let v = self.eval_with(tid, x, line, &mut *host)?;
                match op {
                    UnOp::Not => Value::Bool(!v.truthy().map_err(err)?),
                    UnOp::Neg => match v {
                        Value::Int(i) => Value::Int(-i),
                        Value::Float(x) => Value::Float(-x),
                        Value::List(l) => {
                            let mut out = Vec::with_capacity(l.len());
                            for it in l {
                                out.push(Value::Float(-it.as_f64().map_err(err)?));
                            }
                            Value::List(out)
                        }
                        other => return rt(line, format!("cannot negate a {}", other.type_name())),
                    },
                }
            }
            Expr::Binary(op, a, b) => {
                let va = self.eval_with(tid, a, line, &mut *host)?;
                // short-circuit boolean operators
                match op {
                    BinOp::And if !va.truthy().map_err(err)? => return Ok(Value::Bool(false)),
                    BinOp::Or if va.truthy().map_err(err)? => return Ok(Value::Bool(true)),
                    _ => {}
                }
                let vb = self.eval_with(tid, b, line, &mut *host)?;
                binary(*op, &va, &vb).map_err(err)?
            }
            Expr::Run(name) => {
                let Some(f) = self.funcs.get(name).cloned() else {
                    return rt(line, format!("thread '{name}' is not defined"));
                };
                if f.kind != FuncKind::Thread {
                    return rt(line, format!("'{name}' is not a thread"));
                }
                let id = self.threads.len();
                self.threads.push(ScriptThread {
                    name: name.clone(),
                    frames: vec![Frame {
                        block: f.body.clone(),
                        pc: 0,
                        kind: FrameKind::Func {
                            locals: HashMap::new(),
                            declared_global: HashSet::new(),
                            is_main: false,
                            ret: RetTarget::Discard,
                        },
                    }],
                    wait: Wait::None,
                    done: false,
                });
                Value::Thread(id)
            }
            Expr::Call { name, args } => {
                if let Some(f) = self.funcs.get(name).cloned() {
                    return self.call_sync(tid, &f, args, line, host);
                }
                let mut vals = Vec::with_capacity(args.len());
                for a in args {
                    vals.push((
                        a.name.clone(),
                        self.eval_with(tid, &a.value, line, &mut *host)?,
                    ));
                }
                if let Some(v) = builtins::call_pure(name, &vals).map_err(err)? {
                    return Ok(v);
                }
                match host.call(tid, name, &vals, line).map_err(err)? {
                    Some(Outcome::Value(v)) => v,
                    Some(Outcome::Block(_)) => {
                        return rt(line, format!("'{name}' waits, so it must be called as a statement, not inside an expression"))
                    }
                    None => return rt(line, format!("function '{name}' is not defined or not supported")),
                }
            }
        })
    }

    /// Runs user function `f` to completion on its own frame stack (expression context).
    fn call_sync(
        &mut self,
        tid: usize,
        f: &Rc<FuncDef>,
        args: &[Arg],
        line: u32,
        host: &mut dyn Host,
    ) -> Result<Value, RuntimeError> {
        let frame = self.call_frame(
            tid,
            f,
            args,
            line,
            RetTarget::Assign(Target::Var("\u{0}ret".into())),
            &mut *host,
        )?;
        let saved = std::mem::replace(&mut self.threads[tid].frames, vec![frame]);
        let saved_wait = self.threads[tid].wait;
        let saved_line = self.current_line;
        let mut steps = 0u64;
        let result = loop {
            steps += 1;
            if steps > 10_000_000 {
                break rt(line, format!("function '{}' did not return", f.name));
            }
            let Some(frame) = self.threads[tid].frames.last() else {
                break Ok(());
            };
            if frame.pc >= frame.block.len() {
                let fr = self.threads[tid].frames.pop().expect("frame");
                if let FrameKind::Func { ret, .. } = fr.kind {
                    // returning from the called function itself: value None
                    if self.threads[tid].frames.is_empty() {
                        self.globals.insert("\u{0}ret".into(), Value::None);
                        break Ok(());
                    }
                    if let Err(e) = self.deliver(tid, ret, Value::None, line) {
                        break Err(e);
                    }
                }
                continue;
            }
            let block = frame.block.clone();
            let stmt = &block[frame.pc];
            let r = self.exec(tid, stmt, &mut *host);
            match r {
                Ok(Flow::Next) => {}
                Ok(Flow::Block) => {
                    break rt(stmt.line, format!("function '{}' waits (motion, sleep or sync), so it must be called as a statement, not inside an expression", f.name))
                }
                Ok(Flow::Halt) => break rt(stmt.line, "halt inside an expression"),
                Err(e) => break Err(e),
            }
        };
        self.threads[tid].frames = saved;
        self.threads[tid].wait = saved_wait;
        self.current_line = saved_line;
        result?;
        // the return value was delivered to the hidden "\0ret" variable: a local of the
        // callee frame (already gone) or a global when the callee frame was the only one.
        Ok(self.globals.remove("\u{0}ret").unwrap_or(Value::None))
    }

    /// Names of the threads that are still alive (debugging).
    pub fn live_threads(&self) -> Vec<&str> {
        self.threads
            .iter()
            .filter(|t| !t.done)
            .map(|t| t.name.as_str())
            .collect()
    }
}

/// Host for contexts without robot access (assignment indices, parameter defaults).
struct NoHost;

impl Host for NoHost {
    fn call(
        &mut self,
        _: usize,
        _: &str,
        _: &[(Option<String>, Value)],
        _: u32,
    ) -> Result<Option<Outcome>, String> {
        Ok(None)
    }
    fn wait_done(&mut self, _: Wait) -> bool {
        true
    }
}

fn num_op(op: BinOp, x: f64, y: f64) -> Result<Value, String> {
    Ok(match op {
        BinOp::Add => Value::Float(x + y),
        BinOp::Sub => Value::Float(x - y),
        BinOp::Mul => Value::Float(x * y),
        BinOp::Div => {
            if y == 0.0 {
                return Err("division by zero".into());
            }
            Value::Float(x / y)
        }
        BinOp::Mod => {
            if y == 0.0 {
                return Err("modulo by zero".into());
            }
            Value::Float(x % y)
        }
        BinOp::Lt => Value::Bool(x < y),
        BinOp::Le => Value::Bool(x <= y),
        BinOp::Gt => Value::Bool(x > y),
        BinOp::Ge => Value::Bool(x >= y),
        BinOp::Eq => Value::Bool(x == y),
        BinOp::Ne => Value::Bool(x != y),
        _ => unreachable!("boolean ops handled by caller"),
    })
}

/// Applies a binary operator (URScript semantics: int op int stays int, except `/`).
pub fn binary(op: BinOp, a: &Value, b: &Value) -> Result<Value, String> {
    use Value as V;
    match op {
        BinOp::And | BinOp::Or | BinOp::Xor => {
            let (x, y) = (a.truthy()?, b.truthy()?);
            return Ok(V::Bool(match op {
                BinOp::And => x && y,
                BinOp::Or => x || y,
                _ => x ^ y,
            }));
        }
        _ => {}
    }
    match (a, b) {
        (V::Int(x), V::Int(y)) => Ok(match op {
            BinOp::Add => V::Int(x.wrapping_add(*y)),
            BinOp::Sub => V::Int(x.wrapping_sub(*y)),
            BinOp::Mul => V::Int(x.wrapping_mul(*y)),
            BinOp::Div => {
                if *y == 0 {
                    return Err("division by zero".into());
                }
                if x % y == 0 {
                    V::Int(x / y)
                } else {
                    V::Float(*x as f64 / *y as f64)
                }
            }
            BinOp::Mod => {
                if *y == 0 {
                    return Err("modulo by zero".into());
                }
                V::Int(x.rem_euclid(*y))
            }
            _ => return num_op(op, *x as f64, *y as f64),
        }),
        (V::Int(_) | V::Float(_) | V::Bool(_), V::Int(_) | V::Float(_) | V::Bool(_)) => {
            num_op(op, a.as_f64()?, b.as_f64()?)
        }
        (V::Str(x), V::Str(y)) => match op {
            BinOp::Eq => Ok(V::Bool(x == y)),
            BinOp::Ne => Ok(V::Bool(x != y)),
            BinOp::Add => Ok(V::Str(format!("{x}{y}"))),
            _ => Err(format!("operator {op:?} is not defined for strings")),
        },
        (V::Pose(x), V::Pose(y)) if matches!(op, BinOp::Add | BinOp::Sub) => {
            let mut out = [0.0; 6];
            for i in 0..6 {
                out[i] = if op == BinOp::Add {
                    x[i] + y[i]
                } else {
                    x[i] - y[i]
                };
            }
            Ok(V::Pose(out))
        }
        (V::List(x), V::List(y)) if matches!(op, BinOp::Add | BinOp::Sub) => {
            if x.len() != y.len() {
                return Err(format!("list lengths differ ({} and {})", x.len(), y.len()));
            }
            let mut out = Vec::with_capacity(x.len());
            for (p, q) in x.iter().zip(y) {
                out.push(binary(op, p, q)?);
            }
            Ok(V::List(out))
        }
        (V::List(x), s @ (V::Int(_) | V::Float(_))) if matches!(op, BinOp::Mul | BinOp::Div) => {
            let mut out = Vec::with_capacity(x.len());
            for p in x {
                out.push(binary(op, p, s)?);
            }
            Ok(V::List(out))
        }
        (s @ (V::Int(_) | V::Float(_)), V::List(y)) if op == BinOp::Mul => {
            let mut out = Vec::with_capacity(y.len());
            for q in y {
                out.push(binary(op, s, q)?);
            }
            Ok(V::List(out))
        }
        (x, y) => match op {
            BinOp::Eq => Ok(V::Bool(x == y)),
            BinOp::Ne => Ok(V::Bool(x != y)),
            _ => Err(format!(
                "operator {op:?} is not defined for {} and {}",
                x.type_name(),
                y.type_name()
            )),
        },
    }
}
