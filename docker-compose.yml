# A server and scalable workers:
#
#   export RLFLOW_TOKEN=$(openssl rand -hex 24)
#   docker compose up --build --scale worker=4
#   rlflow-cli --server http://127.0.0.1:7878 submit ppo TGV --seeds 10
#
# REST and gRPC share port 7878. The server keeps its SQLite database (and
# the TURB dataset, which workers download from it once and check by sha256)
# in the `data` volume; each worker keeps its copy of the dataset in its own
# anonymous volume. Scaled workers need no name or port of their own: they
# lease jobs from the server.
services:
  server:
    build: .
    image: rlflow
    command: ["rlflow-server", "--listen", "0.0.0.0:7878", "--data-dir", "/data", "--workers", "0"]
    environment:
      RLFLOW_TOKEN: ${RLFLOW_TOKEN:?set RLFLOW_TOKEN}
      RUST_LOG: info,sqlx=warn
    ports:
      - "127.0.0.1:7878:7878"
    volumes:
      - data:/data
    stop_signal: SIGTERM
    restart: unless-stopped

  worker:
    image: rlflow
    depends_on:
      - server
    command: ["rlflow-worker", "--server", "http://server:7878", "--data-dir", "/home/rlflow/data"]
    environment:
      RLFLOW_TOKEN: ${RLFLOW_TOKEN:?set RLFLOW_TOKEN}
      RUST_LOG: info
    # SIGTERM gives running jobs back to the queue; allow time to flush.
    stop_signal: SIGTERM
    stop_grace_period: 30s
    restart: unless-stopped

volumes:
  data:
