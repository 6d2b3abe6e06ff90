//! A recipe: the ordered variables of one set-up, with their types. A data package of
//! the recipe is their values, packed big-endian in that order.

use crate::catalog::VarType;
use crate::protocol::RtdeError;

/// One variable's value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Bool(bool),
    Uint8(u8),
    Uint32(u32),
    Uint64(u64),
    Int32(i32),
    Double(f64),
    Vector3d([f64; 3]),
    Vector6d([f64; 6]),
    Vector6Int32([i32; 6]),
    Vector6Uint32([u32; 6]),
}

impl Value {
    pub fn var_type(&self) -> VarType {
        match self {
            Value::Bool(_) => VarType::Bool,
            Value::Uint8(_) => VarType::Uint8,
            Value::Uint32(_) => VarType::Uint32,
            Value::Uint64(_) => VarType::Uint64,
            Value::Int32(_) => VarType::Int32,
            Value::Double(_) => VarType::Double,
            Value::Vector3d(_) => VarType::Vector3d,
            Value::Vector6d(_) => VarType::Vector6d,
            Value::Vector6Int32(_) => VarType::Vector6Int32,
            Value::Vector6Uint32(_) => VarType::Vector6Uint32,
        }
    }

    /// The zero of a type (what a test server sends for a variable it has no data for).
    pub fn zero(t: VarType) -> Value {
        match t {
            VarType::Bool => Value::Bool(false),
            VarType::Uint8 => Value::Uint8(0),
            VarType::Uint32 => Value::Uint32(0),
            VarType::Uint64 => Value::Uint64(0),
            VarType::Int32 => Value::Int32(0),
            VarType::Double => Value::Double(0.0),
            VarType::Vector3d => Value::Vector3d([0.0; 3]),
            VarType::Vector6d => Value::Vector6d([0.0; 6]),
            VarType::Vector6Int32 => Value::Vector6Int32([0; 6]),
            VarType::Vector6Uint32 => Value::Vector6Uint32([0; 6]),
        }
    }

    fn write(&self, out: &mut Vec<u8>) {
        match self {
            Value::Bool(b) => out.push(u8::from(*b)),
            Value::Uint8(v) => out.push(*v),
            Value::Uint32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Uint64(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Int32(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Double(v) => out.extend_from_slice(&v.to_be_bytes()),
            Value::Vector3d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6d(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Int32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
            Value::Vector6Uint32(v) => v.iter().for_each(|x| out.extend_from_slice(&x.to_be_bytes())),
        }
    }

    /// Reads one value of type `t` from `b` (exactly `t.size()` bytes).
    fn read(t: VarType, b: &[u8]) -> Value {
        let f = |k: usize| f64::from_be_bytes(b[8 * k..8 * k + 8].try_into().expect("8 bytes"));
        let i = |k: usize| i32::from_be_bytes(b[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        let u = |k: usize| u32::from_be_bytes(b[4 * k..4 * k + 4].try_into().expect("4 bytes"));
        match t {
            VarType::Bool => Value::Bool(b[0] != 0),
            VarType::Uint8 => Value::Uint8(b[0]),
            VarType::Uint32 => Value::Uint32(u(0)),
            VarType::Uint64 => Value::Uint64(u64::from_be_bytes(b[..8].try_into().expect("8 bytes"))),
            VarType::Int32 => Value::Int32(i(0)),
            VarType::Double => Value::Double(f(0)),
            VarType::Vector3d => Value::Vector3d(std::array::from_fn(f)),
            VarType::Vector6d => Value::Vector6d(std::array::from_fn(f)),
            VarType::Vector6Int32 => Value::Vector6Int32(std::array::from_fn(i)),
            VarType::Vector6Uint32 => Value::Vector6Uint32(std::array::from_fn(u)),
        }
    }

    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Double(v) => Some(*v),
            Value::Int32(v) => Some(*v as f64),
            Value::Uint32(v) => Some(*v as f64),
            Value::Uint8(v) => Some(*v as f64),
            Value::Uint64(v) => Some(*v as f64),
            Value::Bool(b) => Some(f64::from(u8::from(*b))),
            _ => None,
        }
    }

    pub fn as_vector6(&self) -> Option<[f64; 6]> {
        match self {
            Value::Vector6d(v) => Some(*v),
            Value::Vector6Int32(v) => Some(v.map(f64::from)),
            Value::Vector6Uint32(v) => Some(v.map(f64::from)),
            _ => None,
        }
    }
}

/// The variables of one set-up, in order, with the types the controller gave them.
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    pub id: u8,
    pub names: Vec<String>,
    pub types: Vec<VarType>,
}

impl Recipe {
    /// A recipe from a set-up reply: every name must have come back with a type (the
    /// controller answers `NOT_FOUND` or `IN_USE` for one it will not serve).
    pub fn from_reply(id: u8, names: &[String], types: &[String]) -> Result<Recipe, RtdeError> {
        if names.len() != types.len() {
            return Err(RtdeError::Recipe(format!("{} variables asked for, {} types answered", names.len(), types.len())));
        }
        let mut bad = Vec::new();
        let mut ts = Vec::with_capacity(types.len());
        for (n, t) in names.iter().zip(types) {
            match VarType::from_name(t) {
                Some(t) => ts.push(t),
                None => bad.push(format!("{n}: {t}")),
            }
        }
        if !bad.is_empty() {
            return Err(RtdeError::Recipe(format!("the controller does not serve {}", bad.join(", "))));
        }
        // Every type known and still refused: the frequency, or a stream already running.
        if id == 0 {
            return Err(RtdeError::Recipe("the controller refused the recipe (recipe id 0)".into()));
        }
        Ok(Recipe { id, names: names.to_vec(), types: ts })
    }

    /// Bytes of one data package's values.
    pub fn payload_size(&self) -> usize {
        self.types.iter().map(|t| t.size()).sum()
    }

    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// A data package's payload (after the recipe id) as values.
    pub fn decode(&self, payload: &[u8]) -> Result<Vec<Value>, RtdeError> {
        if payload.len() != self.payload_size() {
            return Err(RtdeError::Payload {
                what: "data package",
                got: payload.len(),
                expected: format!("{} for recipe {}", self.payload_size(), self.id),
            });
        }
        let mut at = 0;
        Ok(self
            .types
            .iter()
            .map(|t| {
                let v = Value::read(*t, &payload[at..at + t.size()]);
                at += t.size();
                v
            })
            .collect())
    }

    /// The payload of `values`, which must match the recipe's types in order.
    pub fn encode(&self, values: &[Value]) -> Result<Vec<u8>, RtdeError> {
        if values.len() != self.types.len() {
            return Err(RtdeError::Recipe(format!("{} values for a recipe of {}", values.len(), self.types.len())));
        }
        let mut out = Vec::with_capacity(self.payload_size());
        for ((v, t), n) in values.iter().zip(&self.types).zip(&self.names) {
            if v.var_type() != *t {
                return Err(RtdeError::Recipe(format!("{n}: a {} value for a {t} variable", v.var_type())));
            }
            v.write(&mut out);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(v: &[&str]) -> Vec<String> {
        v.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn values_round_trip_through_a_data_package() {
        let r = Recipe::from_reply(
            1,
            &names(&["timestamp", "actual_q", "robot_mode", "runtime_state", "joint_mode", "input_bit_register_64"]),
            &names(&["DOUBLE", "VECTOR6D", "INT32", "UINT32", "VECTOR6INT32", "BOOL"]),
        )
        .unwrap();
        let v = vec![
            Value::Double(12.5),
            Value::Vector6d([0.1, -0.2, 0.3, -0.4, 0.5, -0.6]),
            Value::Int32(7),
            Value::Uint32(2),
            Value::Vector6Int32([253; 6]),
            Value::Bool(true),
        ];
        let b = r.encode(&v).unwrap();
        assert_eq!(b.len(), 8 + 48 + 4 + 4 + 24 + 1);
        assert_eq!(&b[..8], &12.5f64.to_be_bytes(), "big-endian, in recipe order");
        assert_eq!(r.decode(&b).unwrap(), v);
        assert_eq!(r.index("runtime_state"), Some(3));
    }

    #[test]
    fn a_refused_or_mismatched_recipe_says_which_variable() {
        let e = Recipe::from_reply(1, &names(&["actual_q", "actual_qdd"]), &names(&["VECTOR6D", "NOT_FOUND"])).unwrap_err();
        assert_eq!(e.to_string(), "the controller does not serve actual_qdd: NOT_FOUND");
        assert!(Recipe::from_reply(0, &[], &[]).is_err());
        assert!(Recipe::from_reply(1, &names(&["a"]), &[]).is_err());
        let r = Recipe::from_reply(2, &names(&["speed_slider_fraction"]), &names(&["DOUBLE"])).unwrap();
        assert!(r.decode(&[0; 7]).is_err(), "a short package");
        assert!(r.encode(&[Value::Int32(1)]).unwrap_err().to_string().contains("speed_slider_fraction: a INT32 value"));
    }
}
