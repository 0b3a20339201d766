# The `fame` binary in a container, for cluster sweeps (deploy/k8s) and servers:
#
#   docker build -f deploy/Dockerfile -t fame:latest .
#   docker run --rm -v "$PWD/out:/results" fame:latest eval --trials 20 --out /results/quick
#
# The build stage compiles the release binary (build.rs builds the UI with Node.js and embeds it;
# the H12 model and tables are compiled in); the run stage is Debian slim with the binary, the
# policy bundles and a font for the evaluation's figures.
FROM rust:1.95-bookworm AS build
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends nodejs npm && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY . .
RUN cargo build --release --locked --bin fame

FROM debian:bookworm-slim
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends fonts-dejavu-core ca-certificates \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /src/target/release/fame /usr/local/bin/fame
COPY policies /opt/fame/policies
WORKDIR /opt/fame
ENTRYPOINT ["fame"]
CMD ["--help"]
