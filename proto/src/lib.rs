//! `maca-proto`: the gRPC contract between the learner and its rollout workers.
//!
//! Role (see `DESIGN.md`): `maca/v1/*.proto` compiled with `protox` + `tonic-prost-build`
//! (no `protoc` needed), plus `From` conversions to the domain types of `maca-sim` and
//! `maca-learner`. Empty until the distributed-service issue lands; the observation layout
//! and scenario that the `Register` RPC will carry already exist as serde values in
//! `maca_sim::EnvDescription`.
