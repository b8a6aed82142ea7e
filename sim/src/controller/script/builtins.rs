//! Pure URScript functions (math, lists, strings, pose algebra): no robot state involved.

use super::value::Value;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// URScript pose `[x, y, z, rx, ry, rz]` to an isometry.
pub fn pose_to_iso(p: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p[0], p[1], p[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
    )
}

/// Isometry to a URScript pose (rotation vector with angle in [0, π]).
pub fn iso_to_pose(t: &Isometry3<f64>) -> [f64; 6] {
    let r = t.rotation.scaled_axis();
    [
        t.translation.x,
        t.translation.y,
        t.translation.z,
        r.x,
        r.y,
        r.z,
    ]
}

/// Bound argument `i` as a pose; an optional argument left out is the zero pose.
fn pose_arg(a: &[Option<Value>], i: usize) -> Result<[f64; 6], String> {
    Ok(a[i]
        .as_ref()
        .map(|v| v.as_pose())
        .transpose()?
        .unwrap_or_default())
}

/// Binds positional and keyword arguments to `params`; `required` leading params must be given.
pub fn bind(
    func: &str,
    params: &[&str],
    required: usize,
    args: &[(Option<String>, Value)],
) -> Result<Vec<Option<Value>>, String> {
    let mut out: Vec<Option<Value>> = vec![None; params.len()];
    let mut pos = 0usize;
    for (name, v) in args {
        let idx = match name {
            None => {
                if pos >= params.len() {
                    return Err(format!(
                        "{func}() takes at most {} arguments, got {}",
                        params.len(),
                        args.len()
                    ));
                }
                pos += 1;
                pos - 1
            }
            Some(n) => params
                .iter()
                .position(|p| p == n)
                .ok_or_else(|| format!("{func}() has no parameter named '{n}'"))?,
        };
        if out[idx].is_some() {
            return Err(format!("{func}(): parameter '{}' given twice", params[idx]));
        }
        out[idx] = Some(v.clone());
    }
    for (i, p) in params.iter().enumerate().take(required) {
        if out[i].is_none() {
            return Err(format!("{func}(): missing argument '{p}'"));
        }
    }
    Ok(out)
}

fn num(args: &[Option<Value>], i: usize, default: f64) -> Result<f64, String> {
    match &args[i] {
        Some(v) => v.as_f64(),
        None => Ok(default),
    }
}

fn unary_math(name: &str, x: f64) -> Option<f64> {
    Some(match name {
        "sin" => x.sin(),
        "cos" => x.cos(),
        "tan" => x.tan(),
        "asin" => x.asin(),
        "acos" => x.acos(),
        "atan" => x.atan(),
        "sqrt" => x.sqrt(),
        "exp" => x.exp(),
        "fabs" => x.abs(),
        "d2r" => x.to_radians(),
        "r2d" => x.to_degrees(),
        _ => return None,
    })
}

/// Evaluates a pure builtin. `Ok(None)` means `name` is not a pure builtin.
pub fn call_pure(name: &str, args: &[(Option<String>, Value)]) -> Result<Option<Value>, String> {
    if let Some(_probe) = unary_math(name, 0.0) {
        let a = bind(name, &["f"], 1, args)?;
        let x = num(&a, 0, 0.0)?;
        let y = unary_math(name, x).unwrap_or(f64::NAN);
        if y.is_nan() {
            return Err(format!("{name}({x}) is not defined"));
        }
        return Ok(Some(Value::Float(y)));
    }
    let v = match name {
        "atan2" => {
            let a = bind(name, &["y", "x"], 2, args)?;
            Value::Float(num(&a, 0, 0.0)?.atan2(num(&a, 1, 0.0)?))
        }
        "pow" => {
            let a = bind(name, &["base", "exponent"], 2, args)?;
            Value::Float(num(&a, 0, 0.0)?.powf(num(&a, 1, 0.0)?))
        }
        "log" => {
            let a = bind(name, &["b", "f"], 2, args)?;
            let (b, f) = (num(&a, 0, 0.0)?, num(&a, 1, 0.0)?);
            if b <= 0.0 || f <= 0.0 || b == 1.0 {
                return Err(format!("log({b}, {f}) is not defined"));
            }
            Value::Float(f.ln() / b.ln())
        }
        "floor" => Value::Int(num(&bind(name, &["f"], 1, args)?, 0, 0.0)?.floor() as i64),
        "ceil" => Value::Int(num(&bind(name, &["f"], 1, args)?, 0, 0.0)?.ceil() as i64),
        "round" => Value::Int(num(&bind(name, &["f"], 1, args)?, 0, 0.0)?.round() as i64),
        "to_num" => {
            let a = bind(name, &["s"], 1, args)?;
            match a[0].as_ref() {
                Some(Value::Str(s)) => {
                    let t = s.trim();
                    if let Ok(i) = t.parse::<i64>() {
                        Value::Int(i)
                    } else {
                        Value::Float(
                            t.parse::<f64>()
                                .map_err(|_| format!("to_num: '{s}' is not a number"))?,
                        )
                    }
                }
                Some(v) => Value::Float(v.as_f64()?),
                None => Value::None,
            }
        }
        "to_str" => Value::Str(
            bind(name, &["val"], 1, args)?[0]
                .as_ref()
                .map(|v| v.to_string())
                .unwrap_or_default(),
        ),
        "str_cat" => {
            let a = bind(name, &["op1", "op2"], 2, args)?;
            Value::Str(format!(
                "{}{}",
                a[0].as_ref().unwrap_or(&Value::None),
                a[1].as_ref().unwrap_or(&Value::None)
            ))
        }
        "str_len" => match &bind(name, &["str"], 1, args)?[0] {
            Some(Value::Str(s)) => Value::Int(s.chars().count() as i64),
            _ => return Err("str_len: expected a string".into()),
        },
        "get_list_length" | "length" => match &bind(name, &["v"], 1, args)?[0] {
            Some(Value::List(l)) => Value::Int(l.len() as i64),
            Some(Value::Pose(_)) => Value::Int(6),
            Some(Value::Str(s)) => Value::Int(s.chars().count() as i64),
            _ => return Err(format!("{name}: expected a list")),
        },
        "norm" => match &bind(name, &["a"], 1, args)?[0] {
            Some(Value::List(l)) => {
                let mut s = 0.0;
                for v in l {
                    s += v.as_f64()?.powi(2);
                }
                Value::Float(s.sqrt())
            }
            Some(Value::Pose(p)) => Value::Float(p.iter().map(|x| x * x).sum::<f64>().sqrt()),
            Some(v) => Value::Float(v.as_f64()?.abs()),
            None => Value::None,
        },
        "max" | "min" => {
            let a = bind(name, &["a", "b"], 2, args)?;
            let (x, y) = (
                a[0].clone().unwrap_or(Value::None),
                a[1].clone().unwrap_or(Value::None),
            );
            let (fx, fy) = (x.as_f64()?, y.as_f64()?);
            let pick_x = if name == "max" { fx >= fy } else { fx <= fy };
            if pick_x {
                x
            } else {
                y
            }
        }
        "pose_trans" => {
            let a = bind(name, &["p_from", "p_from_to"], 2, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            Value::Pose(iso_to_pose(&(pose_to_iso(&p1) * pose_to_iso(&p2))))
        }
        "pose_inv" => {
            let a = bind(name, &["p_from"], 1, args)?;
            let p = pose_arg(&a, 0)?;
            Value::Pose(iso_to_pose(&pose_to_iso(&p).inverse()))
        }
        "pose_add" => {
            // translation added, rotation composed: R = R1 · R2 (URScript manual)
            let a = bind(name, &["p_1", "p_2"], 2, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            let (t1, t2) = (pose_to_iso(&p1), pose_to_iso(&p2));
            let iso = Isometry3::from_parts(
                Translation3::from(t1.translation.vector + t2.translation.vector),
                t1.rotation * t2.rotation,
            );
            Value::Pose(iso_to_pose(&iso))
        }
        "pose_sub" => {
            let a = bind(name, &["p_to", "p_from"], 2, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            let (t1, t2) = (pose_to_iso(&p1), pose_to_iso(&p2));
            let iso = Isometry3::from_parts(
                Translation3::from(t1.translation.vector - t2.translation.vector),
                t2.rotation.inverse() * t1.rotation,
            );
            Value::Pose(iso_to_pose(&iso))
        }
        "pose_dist" => {
            let a = bind(name, &["p_from", "p_to"], 2, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            let d: f64 = (0..6).map(|i| (p1[i] - p2[i]).powi(2)).sum::<f64>().sqrt();
            Value::Float(d)
        }
        "point_dist" => {
            let a = bind(name, &["p_from", "p_to"], 2, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            Value::Float((0..3).map(|i| (p1[i] - p2[i]).powi(2)).sum::<f64>().sqrt())
        }
        "interpolate_pose" => {
            let a = bind(name, &["p_from", "p_to", "alpha"], 3, args)?;
            let p1 = pose_arg(&a, 0)?;
            let p2 = pose_arg(&a, 1)?;
            let s = num(&a, 2, 0.0)?;
            let (t1, t2) = (pose_to_iso(&p1), pose_to_iso(&p2));
            Value::Pose(iso_to_pose(&t1.lerp_slerp(&t2, s)))
        }
        "rpy2rotvec" => {
            let a = bind(name, &["rpy"], 1, args)?;
            let v = list3(a[0].as_ref())?;
            let q = UnitQuaternion::from_euler_angles(v[0], v[1], v[2]);
            let r = q.scaled_axis();
            Value::List(vec![
                Value::Float(r.x),
                Value::Float(r.y),
                Value::Float(r.z),
            ])
        }
        "rotvec2rpy" => {
            let a = bind(name, &["rotation_vector"], 1, args)?;
            let v = list3(a[0].as_ref())?;
            let (r, p, y) =
                UnitQuaternion::from_scaled_axis(Vector3::new(v[0], v[1], v[2])).euler_angles();
            Value::List(vec![Value::Float(r), Value::Float(p), Value::Float(y)])
        }
        _ => return Ok(None),
    };
    Ok(Some(v))
}

fn list3(v: Option<&Value>) -> Result<[f64; 3], String> {
    match v {
        Some(Value::List(l)) if l.len() == 3 => {
            Ok([l[0].as_f64()?, l[1].as_f64()?, l[2].as_f64()?])
        }
        _ => Err("expected a list of 3 numbers".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn call(name: &str, args: Vec<Value>) -> Value {
        let a: Vec<_> = args.into_iter().map(|v| (None, v)).collect();
        call_pure(name, &a).unwrap().unwrap()
    }

    #[test]
    fn pose_trans_and_inverse_are_consistent() {
        let p = Value::Pose([0.1, -0.2, 0.3, 0.2, -1.0, 0.5]);
        let q = Value::Pose([0.4, 0.0, -0.1, 1.5, 0.1, -0.3]);
        let pq = call("pose_trans", vec![p.clone(), q.clone()]);
        let back = call("pose_trans", vec![call("pose_inv", vec![p.clone()]), pq]);
        let (Value::Pose(b), Value::Pose(qq)) = (back, q) else {
            panic!()
        };
        for i in 0..6 {
            assert!((b[i] - qq[i]).abs() < 1e-12);
        }
        // exact: translation-only composition
        let t = call(
            "pose_trans",
            vec![
                Value::Pose([1.0, 2.0, 3.0, 0.0, 0.0, 0.0]),
                Value::Pose([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ],
        );
        assert_eq!(t, Value::Pose([1.5, 2.0, 3.0, 0.0, 0.0, 0.0]));
        // rotation by pi/2 about z maps x to y
        let t = call(
            "pose_trans",
            vec![
                Value::Pose([0.0, 0.0, 0.0, 0.0, 0.0, std::f64::consts::FRAC_PI_2]),
                Value::Pose([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            ],
        );
        let Value::Pose(t) = t else { panic!() };
        assert!((t[0]).abs() < 1e-12 && (t[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn math_and_binding_errors() {
        assert_eq!(call("floor", vec![Value::Float(2.7)]), Value::Int(2));
        assert_eq!(
            call("max", vec![Value::Int(2), Value::Float(3.5)]),
            Value::Float(3.5)
        );
        assert!(call_pure("sqrt", &[(None, Value::Float(-1.0))]).is_err());
        assert!(call_pure("pose_inv", &[(Some("zz".into()), Value::Int(1))]).is_err());
        assert!(call_pure("no_such", &[]).unwrap().is_none());
        let rv = call(
            "rpy2rotvec",
            vec![Value::List(vec![
                Value::Float(0.0),
                Value::Float(0.0),
                Value::Float(0.5),
            ])],
        );
        assert_eq!(
            rv,
            Value::List(vec![
                Value::Float(0.0),
                Value::Float(0.0),
                Value::Float(0.5)
            ])
        );
    }
}
