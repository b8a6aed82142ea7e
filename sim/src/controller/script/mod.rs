//! URScript: lexer, parser (AST with line numbers) and a cycle-stepped evaluator.

pub mod ast;
pub mod builtins;
pub mod interp;
pub mod lexer;
pub mod parser;
pub mod value;

pub use interp::{Host, Interpreter, Outcome, RuntimeError, Status, Wait};
pub use lexer::SyntaxError;
pub use parser::parse;
pub use value::Value;
