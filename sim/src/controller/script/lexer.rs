//! URScript lexer: source text to tokens with line/column positions.
//!
//! URScript is line oriented: a newline ends a statement (except inside brackets or
//! parentheses), `#` starts a comment that runs to the end of the line, and blocks
//! are closed by the keyword `end`.

use std::fmt;

/// A token kind.
#[derive(Clone, Debug, PartialEq)]
pub enum Tok {
    Ident(String),
    Int(i64),
    Float(f64),
    Str(String),
    // keywords
    Def,
    Sec,
    Thread,
    Run,
    Join,
    Kill,
    While,
    If,
    Elif,
    Else,
    End,
    Return,
    Global,
    Local,
    Break,
    Continue,
    Halt,
    True,
    False,
    And,
    Or,
    Xor,
    Not,
    // punctuation and operators
    LParen,
    RParen,
    LBracket,
    RBracket,
    Comma,
    Colon,
    Assign,
    Plus,
    Minus,
    Star,
    Slash,
    Percent,
    Eq,
    Ne,
    Lt,
    Le,
    Gt,
    Ge,
    /// `p[`: the start of a pose literal.
    PoseOpen,
    Newline,
    Eof,
}

impl fmt::Display for Tok {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Tok::Ident(s) => write!(f, "identifier '{s}'"),
            Tok::Int(i) => write!(f, "number {i}"),
            Tok::Float(x) => write!(f, "number {x}"),
            Tok::Str(s) => write!(f, "string \"{s}\""),
            Tok::Newline => write!(f, "end of line"),
            Tok::Eof => write!(f, "end of input"),
            other => write!(f, "'{}'", tok_text(other)),
        }
    }
}

fn tok_text(t: &Tok) -> &'static str {
    match t {
        Tok::Def => "def",
        Tok::Sec => "sec",
        Tok::Thread => "thread",
        Tok::Run => "run",
        Tok::Join => "join",
        Tok::Kill => "kill",
        Tok::While => "while",
        Tok::If => "if",
        Tok::Elif => "elif",
        Tok::Else => "else",
        Tok::End => "end",
        Tok::Return => "return",
        Tok::Global => "global",
        Tok::Local => "local",
        Tok::Break => "break",
        Tok::Continue => "continue",
        Tok::Halt => "halt",
        Tok::True => "True",
        Tok::False => "False",
        Tok::And => "and",
        Tok::Or => "or",
        Tok::Xor => "xor",
        Tok::Not => "not",
        Tok::LParen => "(",
        Tok::RParen => ")",
        Tok::LBracket => "[",
        Tok::RBracket => "]",
        Tok::Comma => ",",
        Tok::Colon => ":",
        Tok::Assign => "=",
        Tok::Plus => "+",
        Tok::Minus => "-",
        Tok::Star => "*",
        Tok::Slash => "/",
        Tok::Percent => "%",
        Tok::Eq => "==",
        Tok::Ne => "!=",
        Tok::Lt => "<",
        Tok::Le => "<=",
        Tok::Gt => ">",
        Tok::Ge => ">=",
        Tok::PoseOpen => "p[",
        _ => "?",
    }
}

/// A token with its 1-based source position.
#[derive(Clone, Debug, PartialEq)]
pub struct Token {
    pub tok: Tok,
    pub line: u32,
    pub col: u32,
}

/// A lexical or syntax error, with its 1-based line and column.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("syntax error on line {line}, column {col}: {message}")]
pub struct SyntaxError {
    pub line: u32,
    pub col: u32,
    pub message: String,
}

fn keyword(s: &str) -> Option<Tok> {
    Some(match s {
        "def" => Tok::Def,
        "sec" => Tok::Sec,
        "thread" => Tok::Thread,
        "run" => Tok::Run,
        "join" => Tok::Join,
        "kill" => Tok::Kill,
        "while" => Tok::While,
        "if" => Tok::If,
        "elif" => Tok::Elif,
        "else" => Tok::Else,
        "end" => Tok::End,
        "return" => Tok::Return,
        "global" => Tok::Global,
        "local" => Tok::Local,
        "break" => Tok::Break,
        "continue" => Tok::Continue,
        "halt" => Tok::Halt,
        "True" | "true" => Tok::True,
        "False" | "false" => Tok::False,
        "and" => Tok::And,
        "or" => Tok::Or,
        "xor" => Tok::Xor,
        "not" => Tok::Not,
        _ => return None,
    })
}

/// Splits URScript source into tokens. Newlines inside `()`/`[]` are dropped; runs of
/// newlines collapse into one `Newline` token. The last token is always `Eof`.
pub fn lex(src: &str) -> Result<Vec<Token>, SyntaxError> {
    let chars: Vec<char> = src.chars().collect();
    let mut out: Vec<Token> = Vec::new();
    let mut i = 0usize;
    let mut line = 1u32;
    let mut col = 1u32;
    let mut depth = 0i32;
    let err = |line, col, message: String| SyntaxError { line, col, message };
    while i < chars.len() {
        let c = chars[i];
        let (tl, tc) = (line, col);
        // helper to advance one char
        macro_rules! bump {
            () => {{
                if chars[i] == '\n' {
                    line += 1;
                    col = 1;
                } else {
                    col += 1;
                }
                i += 1;
            }};
        }
        if c == '\n' {
            bump!();
            if depth == 0 && !matches!(out.last().map(|t| &t.tok), Some(Tok::Newline) | None) {
                out.push(Token {
                    tok: Tok::Newline,
                    line: tl,
                    col: tc,
                });
            }
            continue;
        }
        if c == ';' {
            // URScript tolerates a `;` statement separator on one line.
            bump!();
            if depth == 0 && !matches!(out.last().map(|t| &t.tok), Some(Tok::Newline) | None) {
                out.push(Token {
                    tok: Tok::Newline,
                    line: tl,
                    col: tc,
                });
            }
            continue;
        }
        if c.is_whitespace() {
            bump!();
            continue;
        }
        if c == '\\' && chars.get(i + 1) == Some(&'\n') {
            // explicit line continuation
            bump!();
            bump!();
            continue;
        }
        if c == '#' {
            while i < chars.len() && chars[i] != '\n' {
                bump!();
            }
            continue;
        }
        if c.is_ascii_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_ascii_alphanumeric() || chars[i] == '_') {
                bump!();
            }
            let word: String = chars[start..i].iter().collect();
            if word == "p" && chars.get(i) == Some(&'[') {
                bump!();
                depth += 1;
                out.push(Token {
                    tok: Tok::PoseOpen,
                    line: tl,
                    col: tc,
                });
                continue;
            }
            let tok = keyword(&word).unwrap_or(Tok::Ident(word));
            out.push(Token {
                tok,
                line: tl,
                col: tc,
            });
            continue;
        }
        if c.is_ascii_digit() || (c == '.' && chars.get(i + 1).is_some_and(|d| d.is_ascii_digit()))
        {
            let start = i;
            let mut is_float = false;
            while i < chars.len() && chars[i].is_ascii_digit() {
                bump!();
            }
            if i < chars.len() && chars[i] == '.' {
                is_float = true;
                bump!();
                while i < chars.len() && chars[i].is_ascii_digit() {
                    bump!();
                }
            }
            if i < chars.len() && (chars[i] == 'e' || chars[i] == 'E') {
                let save = (i, line, col);
                bump!();
                if i < chars.len() && (chars[i] == '+' || chars[i] == '-') {
                    bump!();
                }
                if i < chars.len() && chars[i].is_ascii_digit() {
                    is_float = true;
                    while i < chars.len() && chars[i].is_ascii_digit() {
                        bump!();
                    }
                } else {
                    (i, line, col) = save;
                }
            }
            let text: String = chars[start..i].iter().collect();
            if i < chars.len() && (chars[i].is_ascii_alphabetic() || chars[i] == '_') {
                return Err(err(
                    tl,
                    tc,
                    format!("malformed number '{text}{}'", chars[i]),
                ));
            }
            let tok = if is_float {
                Tok::Float(
                    text.parse()
                        .map_err(|_| err(tl, tc, format!("malformed number '{text}'")))?,
                )
            } else {
                match text.parse::<i64>() {
                    Ok(v) => Tok::Int(v),
                    Err(_) => Tok::Float(
                        text.parse()
                            .map_err(|_| err(tl, tc, format!("malformed number '{text}'")))?,
                    ),
                }
            };
            out.push(Token {
                tok,
                line: tl,
                col: tc,
            });
            continue;
        }
        if c == '"' || c == '\'' {
            let quote = c;
            bump!();
            let mut s = String::new();
            loop {
                if i >= chars.len() || chars[i] == '\n' {
                    return Err(err(tl, tc, "unterminated string literal".into()));
                }
                let ch = chars[i];
                if ch == quote {
                    bump!();
                    break;
                }
                if ch == '\\' && i + 1 < chars.len() && chars[i + 1] != '\n' {
                    bump!();
                    let e = chars[i];
                    s.push(match e {
                        'n' => '\n',
                        't' => '\t',
                        'r' => '\r',
                        other => other,
                    });
                    bump!();
                    continue;
                }
                s.push(ch);
                bump!();
            }
            out.push(Token {
                tok: Tok::Str(s),
                line: tl,
                col: tc,
            });
            continue;
        }
        let two: String = chars[i..(i + 2).min(chars.len())].iter().collect();
        let tok2 = match two.as_str() {
            "==" => Some(Tok::Eq),
            "!=" => Some(Tok::Ne),
            "<=" => Some(Tok::Le),
            ">=" => Some(Tok::Ge),
            _ => None,
        };
        if let Some(tok) = tok2 {
            bump!();
            bump!();
            out.push(Token {
                tok,
                line: tl,
                col: tc,
            });
            continue;
        }
        let tok = match c {
            '(' => Tok::LParen,
            ')' => Tok::RParen,
            '[' => Tok::LBracket,
            ']' => Tok::RBracket,
            ',' => Tok::Comma,
            ':' => Tok::Colon,
            '=' => Tok::Assign,
            '+' => Tok::Plus,
            '-' => Tok::Minus,
            '*' => Tok::Star,
            '/' => Tok::Slash,
            '%' => Tok::Percent,
            '<' => Tok::Lt,
            '>' => Tok::Gt,
            other => return Err(err(tl, tc, format!("unexpected character '{other}'"))),
        };
        match tok {
            Tok::LParen | Tok::LBracket => depth += 1,
            Tok::RParen | Tok::RBracket => {
                depth -= 1;
                if depth < 0 {
                    return Err(err(tl, tc, format!("unmatched '{c}'")));
                }
            }
            _ => {}
        }
        bump!();
        out.push(Token {
            tok,
            line: tl,
            col: tc,
        });
    }
    if !matches!(out.last().map(|t| &t.tok), Some(Tok::Newline) | None) {
        out.push(Token {
            tok: Tok::Newline,
            line,
            col,
        });
    }
    out.push(Token {
        tok: Tok::Eof,
        line,
        col,
    });
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds(src: &str) -> Vec<Tok> {
        lex(src).unwrap().into_iter().map(|t| t.tok).collect()
    }

    #[test]
    fn numbers_strings_operators() {
        assert_eq!(
            kinds("x = 1.5e-3 + 2 # c\n"),
            vec![
                Tok::Ident("x".into()),
                Tok::Assign,
                Tok::Float(1.5e-3),
                Tok::Plus,
                Tok::Int(2),
                Tok::Newline,
                Tok::Eof
            ]
        );
        assert_eq!(kinds("'a\\'b' != \"c\"")[0], Tok::Str("a'b".into()));
        assert_eq!(kinds("p[1,2]")[0], Tok::PoseOpen);
        assert_eq!(kinds("p [1]")[0], Tok::Ident("p".into()));
    }

    #[test]
    fn newlines_inside_brackets_are_ignored() {
        let k = kinds("f(1,\n 2)\n\n\ng()");
        assert_eq!(k.iter().filter(|t| **t == Tok::Newline).count(), 2);
    }

    #[test]
    fn errors_have_positions() {
        let e = lex("x = 1\ny = \"abc\n").unwrap_err();
        assert_eq!((e.line, e.col), (2, 5));
        let e = lex("a = 3 $ 4").unwrap_err();
        assert_eq!((e.line, e.col), (1, 7));
        assert!(lex("x = (1))").is_err());
    }
}
