//! The two databases behind one small interface: statements with `$1, $2, …` parameters (both
//! SQLite and PostgreSQL read them, in order of first use) and rows of plain [`Value`]s, so
//! the store writes each query once. SQLite is compiled in (`rusqlite`, bundled); PostgreSQL
//! is reached over TCP (`postgres`, no TLS: a lab network or loopback).

use postgres::types::{ToSql as PgToSql, Type};
use std::time::Duration;

/// A parameter or a result cell.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Value {
    Null,
    Int(i64),
    Real(f64),
    Text(String),
    Bool(bool),
}

impl Value {
    pub(super) fn int(&self) -> Option<i64> {
        match self {
            Value::Int(i) => Some(*i),
            Value::Bool(b) => Some(*b as i64),
            _ => None,
        }
    }
    pub(super) fn real(&self) -> Option<f64> {
        match self {
            Value::Real(f) => Some(*f),
            Value::Int(i) => Some(*i as f64),
            _ => None,
        }
    }
    pub(super) fn text(&self) -> Option<String> {
        match self {
            Value::Text(s) => Some(s.clone()),
            _ => None,
        }
    }
    pub(super) fn boolean(&self) -> bool {
        match self {
            Value::Bool(b) => *b,
            Value::Int(i) => *i != 0,
            _ => false,
        }
    }
}

impl From<i64> for Value {
    fn from(v: i64) -> Self {
        Value::Int(v)
    }
}
impl From<u32> for Value {
    fn from(v: u32) -> Self {
        Value::Int(i64::from(v))
    }
}
impl From<u64> for Value {
    fn from(v: u64) -> Self {
        Value::Int(i64::try_from(v).unwrap_or(i64::MAX))
    }
}
impl From<bool> for Value {
    fn from(v: bool) -> Self {
        Value::Bool(v)
    }
}
impl From<&str> for Value {
    fn from(v: &str) -> Self {
        Value::Text(v.to_owned())
    }
}
impl From<&String> for Value {
    fn from(v: &String) -> Self {
        Value::Text(v.clone())
    }
}
impl<T: Clone + Into<Value>> From<&Option<T>> for Value {
    fn from(v: &Option<T>) -> Self {
        v.clone().map_or(Value::Null, Into::into)
    }
}
impl From<f64> for Value {
    fn from(v: f64) -> Self {
        Value::Real(v)
    }
}
impl From<String> for Value {
    fn from(v: String) -> Self {
        Value::Text(v)
    }
}
impl From<Option<i64>> for Value {
    fn from(v: Option<i64>) -> Self {
        v.map_or(Value::Null, Value::Int)
    }
}

/// A failed statement: what the database said, and whether trying again may succeed (a
/// lock held by another process, a write conflict).
#[derive(Debug)]
pub(super) struct SqlError {
    pub(super) message: String,
    pub(super) busy: bool,
}

/// An open connection to either database.
pub(super) enum Conn {
    Sqlite(rusqlite::Connection),
    Postgres(Box<postgres::Client>),
}

impl Conn {
    /// Connect to a PostgreSQL server (`postgres://…`), waiting at most `timeout`.
    pub(super) fn postgres(url: &str, timeout: Duration) -> Result<Conn, SqlError> {
        let mut config: postgres::Config = url.parse().map_err(pg_error)?;
        config.connect_timeout(timeout);
        let mut client = config.connect(postgres::NoTls).map_err(pg_error)?;
        // The server's notices ("already exists, skipping") are not for the operator.
        client
            .batch_execute("SET client_min_messages = warning")
            .map_err(pg_error)?;
        Ok(Conn::Postgres(Box::new(client)))
    }

    pub(super) fn is_postgres(&self) -> bool {
        matches!(self, Conn::Postgres(_))
    }

    /// Statements without parameters or results, `;`-separated.
    pub(super) fn batch(&mut self, sql: &str) -> Result<(), SqlError> {
        match self {
            Conn::Sqlite(c) => c.execute_batch(sql).map_err(sqlite_error),
            Conn::Postgres(c) => c.batch_execute(sql).map_err(pg_error),
        }
    }

    /// One statement; the rows it returns (none for most writes).
    pub(super) fn query(
        &mut self,
        sql: &str,
        params: &[Value],
    ) -> Result<Vec<Vec<Value>>, SqlError> {
        match self {
            Conn::Sqlite(c) => {
                let mut st = c.prepare_cached(sql).map_err(sqlite_error)?;
                let values: Vec<rusqlite::types::Value> = params.iter().map(to_sqlite).collect();
                let n = st.column_count();
                let mut rows = st
                    .query(rusqlite::params_from_iter(values.iter()))
                    .map_err(sqlite_error)?;
                let mut out = Vec::new();
                while let Some(r) = rows.next().map_err(sqlite_error)? {
                    let mut row = Vec::with_capacity(n);
                    for i in 0..n {
                        row.push(from_sqlite(r.get_ref(i).map_err(sqlite_error)?));
                    }
                    out.push(row);
                }
                Ok(out)
            }
            Conn::Postgres(c) => {
                let boxed: Vec<Box<dyn PgToSql + Sync>> = params.iter().map(to_pg).collect();
                let refs: Vec<&(dyn PgToSql + Sync)> = boxed.iter().map(|b| b.as_ref()).collect();
                let rows = c.query(sql, &refs).map_err(pg_error)?;
                rows.iter().map(from_pg).collect()
            }
        }
    }

    /// The first row's first value (a count, an id `RETURNING`).
    pub(super) fn scalar(&mut self, sql: &str, params: &[Value]) -> Result<Value, SqlError> {
        let rows = self.query(sql, params)?;
        Ok(rows
            .into_iter()
            .next()
            .and_then(|r| r.into_iter().next())
            .unwrap_or(Value::Null))
    }
}

fn to_sqlite(v: &Value) -> rusqlite::types::Value {
    use rusqlite::types::Value as V;
    match v {
        Value::Null => V::Null,
        Value::Int(i) => V::Integer(*i),
        Value::Real(f) => V::Real(*f),
        Value::Text(s) => V::Text(s.clone()),
        Value::Bool(b) => V::Integer(*b as i64),
    }
}

fn from_sqlite(v: rusqlite::types::ValueRef<'_>) -> Value {
    use rusqlite::types::ValueRef as V;
    match v {
        V::Null => Value::Null,
        V::Integer(i) => Value::Int(i),
        V::Real(f) => Value::Real(f),
        V::Text(t) => Value::Text(String::from_utf8_lossy(t).into_owned()),
        V::Blob(_) => Value::Null,
    }
}

/// NULL for a parameter of any type (the server infers the type from the statement).
#[derive(Debug)]
struct PgNull;

impl PgToSql for PgNull {
    fn to_sql(
        &self,
        _: &Type,
        _: &mut postgres::types::private::BytesMut,
    ) -> Result<postgres::types::IsNull, Box<dyn std::error::Error + Sync + Send>> {
        Ok(postgres::types::IsNull::Yes)
    }

    fn accepts(_: &Type) -> bool {
        true
    }

    postgres::types::to_sql_checked!();
}

fn to_pg(v: &Value) -> Box<dyn PgToSql + Sync> {
    match v {
        Value::Null => Box::new(PgNull),
        Value::Int(i) => Box::new(*i),
        Value::Real(f) => Box::new(*f),
        Value::Text(s) => Box::new(s.clone()),
        Value::Bool(b) => Box::new(*b),
    }
}

fn from_pg(row: &postgres::Row) -> Result<Vec<Value>, SqlError> {
    let mut out = Vec::with_capacity(row.len());
    for (i, col) in row.columns().iter().enumerate() {
        let t = col.type_();
        let v = if *t == Type::INT8 {
            row.try_get::<_, Option<i64>>(i).map(|v| v.map(Value::Int))
        } else if *t == Type::INT4 {
            row.try_get::<_, Option<i32>>(i)
                .map(|v| v.map(|x| Value::Int(x.into())))
        } else if *t == Type::FLOAT8 {
            row.try_get::<_, Option<f64>>(i).map(|v| v.map(Value::Real))
        } else if *t == Type::BOOL {
            row.try_get::<_, Option<bool>>(i)
                .map(|v| v.map(Value::Bool))
        } else {
            row.try_get::<_, Option<String>>(i)
                .map(|v| v.map(Value::Text))
        };
        out.push(v.map_err(pg_error)?.unwrap_or(Value::Null));
    }
    Ok(out)
}

pub(super) fn sqlite_error(e: rusqlite::Error) -> SqlError {
    use rusqlite::ErrorCode;
    let busy = matches!(
        e.sqlite_error_code(),
        Some(ErrorCode::DatabaseBusy | ErrorCode::DatabaseLocked)
    );
    SqlError {
        message: e.to_string(),
        busy,
    }
}

fn pg_error(e: postgres::Error) -> SqlError {
    use postgres::error::SqlState;
    let busy = e.code().is_some_and(|c| {
        [
            SqlState::T_R_SERIALIZATION_FAILURE,
            SqlState::T_R_DEADLOCK_DETECTED,
            SqlState::UNIQUE_VIOLATION,
            SqlState::LOCK_NOT_AVAILABLE,
        ]
        .contains(c)
    });
    // The server's own message (with its detail) says more than the client's summary.
    let message = match e.as_db_error() {
        Some(db) => match db.detail() {
            Some(d) => format!("{}: {d}", db.message()),
            None => db.message().to_owned(),
        },
        None => e.to_string(),
    };
    SqlError { message, busy }
}
