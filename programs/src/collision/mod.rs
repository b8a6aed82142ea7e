//! Collision model (parry shapes), allowed-collision matrix, distance queries.
