# rlflow server and worker images (one image, two commands).
#
#   docker build -t rlflow .
#   docker compose up --scale worker=4
#
# Nothing is downloaded at build time but crates: protoc comes from the
# protoc-bin-vendored crate and SQLite is bundled by sqlx.
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release -p rlflow-node -p rlflow-worker -p rlflow-cli --bins

FROM debian:bookworm-slim
RUN useradd --create-home --uid 10001 rlflow && mkdir -p /data && chown rlflow /data
COPY --from=build /src/target/release/rlflow-server /src/target/release/rlflow-worker /src/target/release/rlflow-cli /usr/local/bin/
USER rlflow
VOLUME /data
EXPOSE 7878
# The server binds loopback unless told otherwise; in a container it must
# listen on all interfaces so that workers and the host can reach it.
CMD ["rlflow-server", "--listen", "0.0.0.0:7878", "--data-dir", "/data", "--workers", "0"]
