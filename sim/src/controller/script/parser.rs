//! URScript parser: tokens to [`Program`], with line numbers on every statement.

use super::ast::*;
use super::lexer::{lex, SyntaxError, Tok, Token};
use std::rc::Rc;

/// Parses URScript source text.
pub fn parse(src: &str) -> Result<Program, SyntaxError> {
    let toks = lex(src)?;
    let mut p = Parser { toks, pos: 0 };
    let body = p.block(&[Tok::Eof])?;
    Ok(Program {
        body: Rc::new(body),
    })
}

struct Parser {
    toks: Vec<Token>,
    pos: usize,
}

impl Parser {
    fn peek(&self) -> &Tok {
        &self.toks[self.pos].tok
    }
    fn peek_at(&self, k: usize) -> &Tok {
        &self.toks[(self.pos + k).min(self.toks.len() - 1)].tok
    }
    fn here(&self) -> &Token {
        &self.toks[self.pos]
    }
    fn next(&mut self) -> Token {
        let t = self.toks[self.pos].clone();
        if self.pos + 1 < self.toks.len() {
            self.pos += 1;
        }
        t
    }
    fn err<T>(&self, message: impl Into<String>) -> Result<T, SyntaxError> {
        let t = self.here();
        Err(SyntaxError {
            line: t.line,
            col: t.col,
            message: message.into(),
        })
    }
    fn expect(&mut self, tok: Tok, what: &str) -> Result<Token, SyntaxError> {
        if *self.peek() == tok {
            Ok(self.next())
        } else {
            self.err(format!("expected {what}, found {}", self.peek()))
        }
    }
    fn ident(&mut self, what: &str) -> Result<String, SyntaxError> {
        match self.peek().clone() {
            Tok::Ident(s) => {
                self.next();
                Ok(s)
            }
            other => self.err(format!("expected {what}, found {other}")),
        }
    }
    fn skip_newlines(&mut self) {
        while *self.peek() == Tok::Newline {
            self.next();
        }
    }
    fn end_of_statement(&mut self) -> Result<(), SyntaxError> {
        match self.peek() {
            Tok::Newline => {
                self.next();
                Ok(())
            }
            Tok::Eof => Ok(()),
            other => self.err(format!("expected end of line, found {other}")),
        }
    }

    /// Statements until one of `terminators` (not consumed).
    fn block(&mut self, terminators: &[Tok]) -> Result<Vec<Stmt>, SyntaxError> {
        let mut out = Vec::new();
        loop {
            self.skip_newlines();
            if terminators.contains(self.peek()) {
                return Ok(out);
            }
            if *self.peek() == Tok::Eof {
                return self.err("unexpected end of input: missing 'end'");
            }
            out.push(self.statement()?);
        }
    }

    fn body_until_end(&mut self) -> Result<Block, SyntaxError> {
        let b = self.block(&[Tok::End])?;
        self.expect(Tok::End, "'end'")?;
        self.end_of_statement()?;
        Ok(Rc::new(b))
    }

    fn statement(&mut self) -> Result<Stmt, SyntaxError> {
        let line = self.here().line;
        let kind = match self.peek().clone() {
            Tok::Def | Tok::Sec | Tok::Thread => {
                let kind = match self.next().tok {
                    Tok::Def => FuncKind::Def,
                    Tok::Sec => FuncKind::Sec,
                    _ => FuncKind::Thread,
                };
                let name = self.ident("a function name")?;
                self.expect(Tok::LParen, "'('")?;
                let mut params = Vec::new();
                while *self.peek() != Tok::RParen {
                    let p = self.ident("a parameter name")?;
                    let default = if *self.peek() == Tok::Assign {
                        self.next();
                        Some(self.expr()?)
                    } else {
                        None
                    };
                    params.push((p, default));
                    if *self.peek() == Tok::Comma {
                        self.next();
                    } else if *self.peek() != Tok::RParen {
                        return self.err(format!("expected ',' or ')', found {}", self.peek()));
                    }
                }
                self.next();
                if kind == FuncKind::Thread && !params.is_empty() {
                    return self.err("a thread takes no parameters");
                }
                self.expect(Tok::Colon, "':'")?;
                self.end_of_statement()?;
                let body = self.body_until_end()?;
                return Ok(Stmt {
                    line,
                    kind: StmtKind::Def(Rc::new(FuncDef {
                        kind,
                        name,
                        params,
                        body,
                        line,
                    })),
                });
            }
            Tok::If => {
                self.next();
                let mut branches = Vec::new();
                let mut otherwise = None;
                let cond = self.expr()?;
                self.expect(Tok::Colon, "':'")?;
                self.end_of_statement()?;
                let b = self.block(&[Tok::Elif, Tok::Else, Tok::End])?;
                branches.push((cond, Rc::new(b)));
                loop {
                    match self.next().tok {
                        Tok::Elif => {
                            let c = self.expr()?;
                            self.expect(Tok::Colon, "':'")?;
                            self.end_of_statement()?;
                            let b = self.block(&[Tok::Elif, Tok::Else, Tok::End])?;
                            branches.push((c, Rc::new(b)));
                        }
                        Tok::Else => {
                            self.expect(Tok::Colon, "':'")?;
                            self.end_of_statement()?;
                            otherwise = Some(self.body_until_end()?);
                            break;
                        }
                        _ => {
                            // End
                            self.end_of_statement()?;
                            break;
                        }
                    }
                }
                return Ok(Stmt {
                    line,
                    kind: StmtKind::If {
                        branches,
                        otherwise,
                    },
                });
            }
            Tok::While => {
                self.next();
                let cond = self.expr()?;
                self.expect(Tok::Colon, "':'")?;
                self.end_of_statement()?;
                let body = self.body_until_end()?;
                return Ok(Stmt {
                    line,
                    kind: StmtKind::While { cond, body },
                });
            }
            Tok::Return => {
                self.next();
                let v = if matches!(self.peek(), Tok::Newline | Tok::Eof | Tok::End) {
                    None
                } else {
                    Some(self.expr()?)
                };
                StmtKind::Return(v)
            }
            Tok::Break => {
                self.next();
                StmtKind::Break
            }
            Tok::Continue => {
                self.next();
                StmtKind::Continue
            }
            Tok::Halt => {
                self.next();
                StmtKind::Halt
            }
            Tok::Join => {
                self.next();
                StmtKind::Join(self.expr()?)
            }
            Tok::Kill => {
                self.next();
                StmtKind::Kill(self.expr()?)
            }
            Tok::Global => {
                self.next();
                let name = self.ident("a variable name")?;
                let value = if *self.peek() == Tok::Assign {
                    self.next();
                    Some(self.expr()?)
                } else {
                    None
                };
                StmtKind::Global { name, value }
            }
            Tok::Local => {
                self.next();
                let name = self.ident("a variable name")?;
                self.expect(Tok::Assign, "'='")?;
                StmtKind::Local {
                    name,
                    value: self.expr()?,
                }
            }
            Tok::Elif | Tok::Else | Tok::End => {
                return self.err(format!("{} without a matching block", self.peek()));
            }
            Tok::Ident(name) if *self.peek_at(1) == Tok::Assign => {
                self.next();
                self.next();
                StmtKind::Assign {
                    target: Target::Var(name),
                    value: self.expr()?,
                }
            }
            _ => {
                let e = self.expr()?;
                if *self.peek() == Tok::Assign {
                    let target = match e {
                        Expr::Index(base, idx) => match *base {
                            Expr::Var(n) => Target::Index(n, *idx),
                            _ => {
                                return self.err("can only assign to a variable or a list element")
                            }
                        },
                        _ => return self.err("can only assign to a variable or a list element"),
                    };
                    self.next();
                    StmtKind::Assign {
                        target,
                        value: self.expr()?,
                    }
                } else {
                    StmtKind::Expr(e)
                }
            }
        };
        self.end_of_statement()?;
        Ok(Stmt { line, kind })
    }

    fn expr(&mut self) -> Result<Expr, SyntaxError> {
        self.binary(0)
    }

    fn binop(tok: &Tok) -> Option<(BinOp, u8)> {
        Some(match tok {
            Tok::Or => (BinOp::Or, 1),
            Tok::Xor => (BinOp::Xor, 2),
            Tok::And => (BinOp::And, 3),
            Tok::Eq => (BinOp::Eq, 5),
            Tok::Ne => (BinOp::Ne, 5),
            Tok::Lt => (BinOp::Lt, 5),
            Tok::Le => (BinOp::Le, 5),
            Tok::Gt => (BinOp::Gt, 5),
            Tok::Ge => (BinOp::Ge, 5),
            Tok::Plus => (BinOp::Add, 6),
            Tok::Minus => (BinOp::Sub, 6),
            Tok::Star => (BinOp::Mul, 7),
            Tok::Slash => (BinOp::Div, 7),
            Tok::Percent => (BinOp::Mod, 7),
            _ => return None,
        })
    }

    /// Precedence climbing; `not` binds looser than comparisons, tighter than `and`.
    fn binary(&mut self, min: u8) -> Result<Expr, SyntaxError> {
        let mut lhs = if *self.peek() == Tok::Not && min <= 4 {
            self.next();
            Expr::Unary(UnOp::Not, Box::new(self.binary(4)?))
        } else {
            self.unary()?
        };
        while let Some((op, prec)) = Self::binop(self.peek()) {
            if prec < min {
                break;
            }
            self.next();
            let rhs = self.binary(prec + 1)?;
            lhs = Expr::Binary(op, Box::new(lhs), Box::new(rhs));
        }
        Ok(lhs)
    }

    fn unary(&mut self) -> Result<Expr, SyntaxError> {
        match self.peek() {
            Tok::Minus => {
                self.next();
                let e = self.unary()?;
                Ok(match e {
                    Expr::Int(i) => Expr::Int(-i),
                    Expr::Float(x) => Expr::Float(-x),
                    e => Expr::Unary(UnOp::Neg, Box::new(e)),
                })
            }
            Tok::Plus => {
                self.next();
                self.unary()
            }
            Tok::Not => {
                self.next();
                Ok(Expr::Unary(UnOp::Not, Box::new(self.unary()?)))
            }
            _ => self.postfix(),
        }
    }

    fn postfix(&mut self) -> Result<Expr, SyntaxError> {
        let mut e = self.primary()?;
        while *self.peek() == Tok::LBracket {
            self.next();
            let idx = self.expr()?;
            self.expect(Tok::RBracket, "']'")?;
            e = Expr::Index(Box::new(e), Box::new(idx));
        }
        Ok(e)
    }

    fn list_items(&mut self, close: Tok) -> Result<Vec<Expr>, SyntaxError> {
        let mut items = Vec::new();
        while *self.peek() != close {
            items.push(self.expr()?);
            if *self.peek() == Tok::Comma {
                self.next();
            } else if *self.peek() != close {
                return self.err(format!("expected ',' or ']', found {}", self.peek()));
            }
        }
        self.next();
        Ok(items)
    }

    fn primary(&mut self) -> Result<Expr, SyntaxError> {
        let t = self.next();
        Ok(match t.tok {
            Tok::Int(i) => Expr::Int(i),
            Tok::Float(x) => Expr::Float(x),
            Tok::Str(s) => Expr::Str(s),
            Tok::True => Expr::Bool(true),
            Tok::False => Expr::Bool(false),
            Tok::LParen => {
                let e = self.expr()?;
                self.expect(Tok::RParen, "')'")?;
                e
            }
            Tok::LBracket => Expr::List(self.list_items(Tok::RBracket)?),
            Tok::PoseOpen => {
                let items = self.list_items(Tok::RBracket)?;
                if items.len() != 6 {
                    return Err(SyntaxError {
                        line: t.line,
                        col: t.col,
                        message: format!("a pose p[...] needs 6 elements, found {}", items.len()),
                    });
                }
                Expr::Pose(items)
            }
            Tok::Run => {
                let name = self.ident("a thread name after 'run'")?;
                self.expect(Tok::LParen, "'('")?;
                self.expect(Tok::RParen, "')'")?;
                Expr::Run(name)
            }
            Tok::Ident(name) => {
                if *self.peek() == Tok::LParen {
                    self.next();
                    let mut args = Vec::new();
                    while *self.peek() != Tok::RParen {
                        let kw = match (self.peek().clone(), self.peek_at(1)) {
                            (Tok::Ident(n), Tok::Assign) => {
                                self.next();
                                self.next();
                                Some(n)
                            }
                            _ => None,
                        };
                        if kw.is_none() && args.iter().any(|a: &Arg| a.name.is_some()) {
                            return self.err("positional argument after keyword argument");
                        }
                        let value = self.expr()?;
                        args.push(Arg { name: kw, value });
                        if *self.peek() == Tok::Comma {
                            self.next();
                        } else if *self.peek() != Tok::RParen {
                            return self.err(format!("expected ',' or ')', found {}", self.peek()));
                        }
                    }
                    self.next();
                    Expr::Call { name, args }
                } else {
                    Expr::Var(name)
                }
            }
            other => {
                return Err(SyntaxError {
                    line: t.line,
                    col: t.col,
                    message: format!("expected an expression, found {other}"),
                })
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_program_with_blocks() {
        let src = "def prog():\n  global n = 0\n  thread t():\n    sync()\n  end\n  h = run t()\n  while n < 3:\n    if n == 1:\n      n = n + 1\n    elif n == 2:\n      n = n + 1\n    else:\n      n = n + 1\n    end\n  end\n  join h\n  movej([0,0,0,0,0,0], a=1.2, v=0.5)\nend\n";
        let p = parse(src).unwrap();
        assert_eq!(p.body.len(), 1);
        let StmtKind::Def(f) = &p.body[0].kind else {
            panic!()
        };
        assert_eq!(f.name, "prog");
        assert_eq!(f.body.len(), 6);
        assert_eq!(f.body[3].line, 7);
        let StmtKind::Expr(Expr::Call { args, .. }) = &f.body[5].kind else {
            panic!()
        };
        assert_eq!(args[1].name.as_deref(), Some("a"));
    }

    #[test]
    fn precedence() {
        let p = parse("x = 1 + 2 * 3 == 7 and not False\n").unwrap();
        let StmtKind::Assign { value, .. } = &p.body[0].kind else {
            panic!()
        };
        let Expr::Binary(BinOp::And, l, _) = value else {
            panic!("{value:?}")
        };
        assert!(matches!(**l, Expr::Binary(BinOp::Eq, _, _)));
    }

    #[test]
    fn syntax_errors_name_the_line() {
        let cases = [
            ("def f():\n  x = 1\n  if x > 0\n    x = 2\n  end\nend\n", 3),
            ("def f():\n  movej([1,2,3)\nend\n", 2),
            ("def f():\n  x = 1\n", 3),
            ("x = p[1,2,3]\n", 1),
            ("def f():\n  x = 1\n  end\nend\nend\n", 4),
            ("\n\nfoo(a=1, 2)\n", 3),
        ];
        for (src, line) in cases {
            let e = parse(src).unwrap_err();
            assert_eq!(e.line, line, "{src:?}: {e}");
            assert!(e.to_string().contains(&format!("line {line}")));
        }
    }

    #[test]
    fn index_assignment() {
        let p = parse("a = [1,2]\na[1] = 5\n").unwrap();
        assert!(
            matches!(&p.body[1].kind, StmtKind::Assign { target: Target::Index(n, _), .. } if n == "a")
        );
    }
}
