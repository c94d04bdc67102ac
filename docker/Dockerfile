# AR3L images: one build stage, three slim runtime targets, and the scaled stack's proxy.
#
#   podman build -f docker/Dockerfile --target reward-server -t ar3l-reward-server .
#   podman build -f docker/Dockerfile --target labeler       -t ar3l-labeler .
#   podman build -f docker/Dockerfile --target cpp-trainer   -t ar3l-cpp-trainer .
#   podman build -f docker/Dockerfile --target proxy         -t ar3l-proxy .
#   (docker build ... the same; with podman add --format docker, or HEALTHCHECK is dropped)
#
# The context is the repository root. Build with the host's ccache mounted and the host's source
# path as SRC_DIR and the compiles are cache hits of the host's own build (see docker/README.md):
#   podman build -v "$(ccache -k cache_dir):/ccache:z" --build-arg SRC_DIR="$PWD" ...
# scripts/container-test does exactly that. Without the mount ccache starts empty; nothing else
# changes.
ARG BASE_IMAGE=debian:bookworm-slim

# ---- build: the package list of scripts/packages.txt, then only the binaries the images need --
FROM ${BASE_IMAGE} AS build
ENV DEBIAN_FRONTEND=noninteractive
# dpkg without fsync: a crashed image build is simply rebuilt (what Debian's images used to ship
# as docker-apt-speedup).
RUN echo force-unsafe-io >/etc/dpkg/dpkg.cfg.d/docker-apt-speedup
# The same list and script as a developer machine (scripts/install-deps); one layer, cached
# until one of the two files changes.
COPY scripts/packages.txt scripts/install-deps /opt/ar3l-deps/
RUN /opt/ar3l-deps/install-deps && apt-get clean && rm -rf /var/lib/apt/lists/*

# Where the sources go. The default is /src; scripts/container-test passes the host checkout's
# path so that compiler command lines, and so ccache keys, equal the host build's.
ARG SRC_DIR=/src
# ccache: /ccache is meant to be a mount of a ccache directory (the host's); CCACHE_BASEDIR
# makes the keys of paths below SRC_DIR relative, so a build at another SRC_DIR hits too.
ARG CCACHE_BASEDIR=
ENV CCACHE_DIR=/ccache CCACHE_BASEDIR=${CCACHE_BASEDIR} LANG=C.UTF-8
# A RUN first, so that the layer cache tells one SRC_DIR from another: buildah (1.28, Debian's
# podman 4.3) records WORKDIR ${SRC_DIR} and COPY . . unexpanded, so without it a build at a new
# path reused the WORKDIR and COPY layers of an identical tree built at another path, and cmake
# then ran in an empty directory. A RUN's cache key carries the build args' values.
RUN mkdir -p "${SRC_DIR}"
WORKDIR ${SRC_DIR}
COPY . .
# Configure like `make build` (Release, Ninja, ccache as the launcher) and build only what the
# images ship, plus the Python stubs (build/python, for clients outside): no tests, no benchmarks.
RUN cmake -S . -B build -G Ninja -DCMAKE_BUILD_TYPE=Release \
 && ccache -z >/dev/null \
 && cmake --build build -j "$(nproc)" --target \
      ar3l-reward-server ar3l-labeler ar3l-health-probe ar3l-cpp-trainer ar3l_proto_python \
 && ccache -s \
 && mkdir -p /out/bin \
 && cp build/services/reward/server/ar3l-reward-server build/services/labeler/ar3l-labeler \
       build/tools/ar3l-health-probe build/examples/ar3l-cpp-trainer /out/bin/ \
 && strip /out/bin/*

# ---- runtime-base: the libraries every binary needs, a non-root user, /data ------------------
FROM ${BASE_IMAGE} AS runtime-base
ENV DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8
RUN echo force-unsafe-io >/etc/dpkg/dpkg.cfg.d/docker-apt-speedup
COPY scripts/runtime-packages.txt scripts/install-runtime-deps /opt/ar3l-deps/
RUN /opt/ar3l-deps/install-runtime-deps && apt-get clean && rm -rf /var/lib/apt/lists/*
RUN groupadd --gid 10001 ar3l \
 && useradd --uid 10001 --gid ar3l --home-dir /data --no-create-home --shell /usr/sbin/nologin ar3l \
 && mkdir -p /data && chown ar3l:ar3l /data
COPY --from=build /out/bin/ar3l-health-probe /usr/local/bin/
WORKDIR /data

# ---- reward-server ---------------------------------------------------------------------------
FROM runtime-base AS reward-server
RUN /opt/ar3l-deps/install-runtime-deps reward-server \
 && apt-get clean && rm -rf /var/lib/apt/lists/*
COPY --from=build /out/bin/ar3l-reward-server /usr/local/bin/
RUN ! ldd /usr/local/bin/ar3l-reward-server /usr/local/bin/ar3l-health-probe | grep 'not found'
USER ar3l
VOLUME ["/data"]
# gRPC (ar3l.v1.RewardService, grpc.health.v1, reflection) and Prometheus /metrics, /healthz.
EXPOSE 50051 9464
# The probe address follows the --listen port; change both together.
ENV AR3L_HEALTH_ADDRESS=127.0.0.1:50051
HEALTHCHECK --interval=10s --timeout=5s --start-period=30s --retries=3 \
  CMD ar3l-health-probe "$AR3L_HEALTH_ADDRESS" ar3l.v1.RewardService --timeout-ms 4000 -q
# The bearer token, if any: AR3L_AUTH_TOKEN, or --auth-token-file /run/secrets/... (a mount).
ENTRYPOINT ["ar3l-reward-server"]
CMD ["--listen", "0.0.0.0:50051", "--db", "/data/ar3l.db", "--metrics-listen", "0.0.0.0:9464"]

# ---- labeler ---------------------------------------------------------------------------------
FROM runtime-base AS labeler
RUN /opt/ar3l-deps/install-runtime-deps labeler \
 && apt-get clean && rm -rf /var/lib/apt/lists/*
COPY --from=build /out/bin/ar3l-labeler /usr/local/bin/
COPY docker/labeler-entrypoint.sh /usr/local/bin/ar3l-labeler-entrypoint
RUN ! ldd /usr/local/bin/ar3l-labeler /usr/local/bin/ar3l-health-probe | grep 'not found'
USER ar3l
VOLUME ["/data"]
# LabelerService (LabelPair, stats, grpc.health.v1) and Prometheus /metrics, /healthz.
EXPOSE 50061 9465
# The probe follows the port of AR3L_LABELER_LISTEN (the entrypoint's --listen).
ENV AR3L_LABELER_LISTEN=0.0.0.0:50061
HEALTHCHECK --interval=10s --timeout=5s --start-period=20s --retries=3 \
  CMD ar3l-health-probe "127.0.0.1:${AR3L_LABELER_LISTEN##*:}" ar3l.v1.LabelerService \
      --timeout-ms 4000 -q
# No arguments: `serve` configured from AR3L_* variables (see the entrypoint); with arguments,
# they go to ar3l-labeler as they are (`serve ...`, `batch ...`, `eval ...`, `--help`).
ENTRYPOINT ["ar3l-labeler-entrypoint"]

# ---- cpp-trainer: the demo trainer (RingWorld envs + scripted teacher over gRPC) ----------------
FROM runtime-base AS cpp-trainer
RUN /opt/ar3l-deps/install-runtime-deps cpp-trainer
COPY --from=build /out/bin/ar3l-cpp-trainer /usr/local/bin/
RUN ! ldd /usr/local/bin/ar3l-cpp-trainer | grep 'not found'
USER ar3l
ENTRYPOINT ["ar3l-cpp-trainer"]
CMD ["127.0.0.1:50051"]

# ---- proxy: nginx routing gRPC calls to reward-server replicas by session (docs/scaling.md) -----
# Not built on the build stage: Debian's nginx-light and the config of docker/scale/. The
# config names the replicas (reward-0:50051 ... for docker/compose.scale.yaml); another list is
# a mount over /etc/ar3l/nginx.conf.in (docker/k8s/ does that with a ConfigMap).
FROM ${BASE_IMAGE} AS proxy
ENV DEBIAN_FRONTEND=noninteractive LANG=C.UTF-8
RUN echo force-unsafe-io >/etc/dpkg/dpkg.cfg.d/docker-apt-speedup
COPY scripts/runtime-packages.txt scripts/install-runtime-deps /opt/ar3l-deps/
RUN /opt/ar3l-deps/install-runtime-deps proxy && apt-get clean && rm -rf /var/lib/apt/lists/* \
 && groupadd --gid 10001 ar3l \
 && useradd --uid 10001 --gid ar3l --no-create-home --shell /usr/sbin/nologin ar3l
COPY docker/scale/nginx-compose.conf /etc/ar3l/nginx.conf.in
COPY docker/scale/proxy-entrypoint.sh /usr/local/bin/ar3l-proxy-entrypoint
USER ar3l
EXPOSE 50051
ENTRYPOINT ["ar3l-proxy-entrypoint"]
