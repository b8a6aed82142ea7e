//! URScript abstract syntax tree. Every statement carries its 1-based source line.

use std::rc::Rc;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnOp {
    Neg,
    Not,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Mod,
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
    And,
    Or,
    Xor,
}

/// A call argument: positional (`name == None`) or keyword (`a=1.2`).
#[derive(Clone, Debug, PartialEq)]
pub struct Arg {
    pub name: Option<String>,
    pub value: Expr,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Expr {
    Int(i64),
    Float(f64),
    Bool(bool),
    Str(String),
    Var(String),
    List(Vec<Expr>),
    /// `p[x, y, z, rx, ry, rz]`
    Pose(Vec<Expr>),
    Index(Box<Expr>, Box<Expr>),
    Unary(UnOp, Box<Expr>),
    Binary(BinOp, Box<Expr>, Box<Expr>),
    Call {
        name: String,
        args: Vec<Arg>,
    },
    /// `run thread_name()`: starts a thread, evaluates to its handle.
    Run(String),
}

/// Assignment target: `x = …` or `x[i] = …`.
#[derive(Clone, Debug, PartialEq)]
pub enum Target {
    Var(String),
    Index(String, Expr),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FuncKind {
    /// `def`: a function, or the main program.
    Def,
    /// `sec`: a secondary program (no motion).
    Sec,
    /// `thread`
    Thread,
}

#[derive(Clone, Debug, PartialEq)]
pub struct FuncDef {
    pub kind: FuncKind,
    pub name: String,
    pub params: Vec<(String, Option<Expr>)>,
    pub body: Block,
    pub line: u32,
}

pub type Block = Rc<Vec<Stmt>>;

#[derive(Clone, Debug, PartialEq)]
pub struct Stmt {
    pub line: u32,
    pub kind: StmtKind,
}

#[derive(Clone, Debug, PartialEq)]
pub enum StmtKind {
    Expr(Expr),
    Assign {
        target: Target,
        value: Expr,
    },
    /// `global x` or `global x = expr`
    Global {
        name: String,
        value: Option<Expr>,
    },
    /// `local x = expr`
    Local {
        name: String,
        value: Expr,
    },
    If {
        branches: Vec<(Expr, Block)>,
        otherwise: Option<Block>,
    },
    While {
        cond: Expr,
        body: Block,
    },
    Return(Option<Expr>),
    Break,
    Continue,
    Halt,
    Join(Expr),
    Kill(Expr),
    Def(Rc<FuncDef>),
}

/// A parsed script: its top-level statements.
#[derive(Clone, Debug, PartialEq)]
pub struct Program {
    pub body: Block,
}
