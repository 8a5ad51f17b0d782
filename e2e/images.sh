#!/usr/bin/env bash
# The container images of the e2e node, built without Docker and without a registry.
#
#   bash e2e/images.sh build           # e2e/out/images/<name>.tar and images.env
#   bash e2e/images.sh import SOCKET   # into containerd's k8s.io namespace (the CRI's)
#
# docker/*.Dockerfile stay for users with Docker: they compile in release mode inside
# rust:1.95-bookworm and copy each binary onto gcr.io/distroless/cc-debian12:nonroot.
# These images are made from what this machine already has instead: the dev-profile
# binaries of `cargo test --workspace --all-features` (`build` runs it with --no-run,
# which does nothing after CI's test step), stripped of their debug info (the symbols
# stay, for backtraces), plus the shared libraries `ldd` names, taken from this Debian
# 12 host (the glibc distroless cc-debian12 has too), /etc/passwd and /etc/group with
# root (0), redis (999) and nonroot (65532), /tmp and the host's CA bundle. USER
# (numeric) and ENTRYPOINT are the Dockerfiles', WORKDIR distroless nonroot's
# (/home/nonroot) unless noted below. Each image is a single reproducible layer (sorted
# entries, mtime 0, numeric owners, gzip -n) in an OCI image-layout tar, tagged with the
# first 12 hex digits of the layer's diff_id: an identical rebuild keeps its tag, a
# changed binary gets a new one, so the Deployments that use it roll.
#
# Images (rayfarm.local/<name>:<tag>; images.env names them as RAYFARM_IMAGE_<NAME>):
#   operator  /usr/local/bin/rayfarm-operator                  user 65532
#   worker    /usr/local/bin/rayfarm-worker                    user 65532
#   cli       /usr/local/bin/rayfarm, examples/ at /examples   user 65532, /home/nonroot
#   s3        /usr/local/bin/rayfarm-s3 (stands in for MinIO)  user 65532, /data
#   redis     Debian's /usr/bin/redis-server                   user 999, /data
#   pause     the sandbox image, pause.c of the pinned Kubernetes release, static
#                                                              user 65535, /
#   coredns   CoreDNS from e2e/cluster/build.sh's cache        user 65532, /
#
# `build` needs cargo, gcc (with the static glibc of libc6-dev), binutils (strip,
# readelf), go, redis-server and the cluster components' cache (e2e/cluster/build.sh
# builds it once, about 11 minutes cold). An archive whose image did not change is left
# as it is. `import` needs ctr (containerd 1.6); it imports and unpacks each image for
# the default snapshotter (overlayfs; CONTAINERD_SNAPSHOTTER overrides it) unless
# containerd already holds that reference with the same manifest.
set -euo pipefail
umask 022
export LC_ALL=C

here="$(cd "$(dirname "$0")" && pwd)"
repo="$(dirname "$here")"
out="$here/out/images"
IMAGES=(operator worker cli s3 redis pause coredns)

die() {
    echo "images.sh: $*" >&2
    exit 1
}

usage() {
    sed -n '2,5p' "$0" | sed 's/^# \{0,1\}//' >&2
    exit 2
}

# ---- rootfs pieces ---------------------------------------------------------------------

# The files every image has (those of distroless's base, trimmed to what runs here).
base_rootfs() {
    local r=$1
    install -d -m 0755 "$r" "$r/etc" "$r/home" "$r/usr" "$r/usr/local" "$r/usr/local/bin"
    install -d -m 0700 "$r/root"
    install -d -m 0700 -o 65532 -g 65532 "$r/home/nonroot"
    install -d -m 1777 "$r/tmp"
    printf '%s\n' \
        'root:x:0:0:root:/root:/sbin/nologin' \
        'redis:x:999:999:redis:/data:/sbin/nologin' \
        'nonroot:x:65532:65532:nonroot:/home/nonroot:/sbin/nologin' >"$r/etc/passwd"
    printf '%s\n' 'root:x:0:' 'redis:x:999:' 'nonroot:x:65532:' >"$r/etc/group"
    # glibc's default without this file would ask DNS before /etc/hosts.
    printf '%s\n' 'passwd: files' 'group: files' 'hosts: files dns' >"$r/etc/nsswitch.conf"
    chmod 0644 "$r/etc/passwd" "$r/etc/group" "$r/etc/nsswitch.conf"
    if [ -f /etc/ssl/certs/ca-certificates.crt ]; then
        install -d -m 0755 "$r/etc/ssl" "$r/etc/ssl/certs"
        install -m 0644 /etc/ssl/certs/ca-certificates.crt "$r/etc/ssl/certs/"
    fi
}

# Creates the directories of absolute path $2 (its parents, 0755 root) in rootfs $1.
parents() {
    local d
    d=$(dirname "$2")
    [ -d "$1$d" ] || install -d -m 0755 "$1$d"
}

# The shared libraries ELF file $2 loads, at their real paths in rootfs $1, with a
# symlink wherever the name the loader asks for differs (/lib64/ld-linux-x86-64.so.2,
# /lib/x86_64-linux-gnu/* on a merged-/usr host). Nothing for a static executable.
add_libs() {
    local r=$1 elf=$2 deps lib real
    [[ $(readelf -l "$elf") == *"program interpreter"* ]] || return 0
    deps=$(ldd "$elf") || die "ldd $elf failed"
    if grep -q 'not found' <<<"$deps"; then
        die "$elf needs libraries this host lacks:"$'\n'"$(grep 'not found' <<<"$deps")"
    fi
    # "libc.so.6 => /lib/x86_64-linux-gnu/libc.so.6 (0x...)" or "/lib64/ld-linux-x86-64.so.2 (0x...)";
    # linux-vdso.so.1 is the kernel's.
    while read -r lib; do
        real=$(readlink -f "$lib")
        if [ ! -e "$r$real" ]; then
            parents "$r" "$real"
            install -m "$(stat -c %a "$real")" "$real" "$r$real"
        fi
        if [ "$lib" != "$real" ] && [ ! -e "$r$lib" ] && [ ! -L "$r$lib" ]; then
            parents "$r" "$lib"
            ln -s "$real" "$r$lib"
        fi
    done < <(awk '$2 == "=>" && $3 ~ /^\// { print $3 } $1 ~ /^\// { print $1 }' <<<"$deps")
}

# Executable $2 at $3 in rootfs $1 with its libraries; "strip" as $4 drops debug info.
add_exe() {
    local r=$1 src=$2 dest=$3 how=${4:-copy}
    [ -x "$src" ] || die "$src is missing (or not executable)"
    parents "$r" "$dest"
    if [ "$how" = strip ]; then
        strip --strip-debug -o "$r$dest" "$src"
        chmod 0755 "$r$dest"
    else
        install -m 0755 "$src" "$r$dest"
    fi
    add_libs "$r" "$src"
}

# ---- the OCI image ---------------------------------------------------------------------

# Packs rootfs $2 as image $1 with user $3, working directory $4 and entrypoint $5 (a
# JSON array) into $out/$1.tar (unless the archive holds exactly this image already),
# and records its reference in $env_file.
pack() {
    local name=$1 r=$2 user=$3 workdir=$4 entrypoint=$5
    local w="$tmp/$name.oci" layer="$tmp/$name.layer.tar"
    local diff_id ref config cdig ldig lsize manifest mdig
    mkdir -p "$w/blobs/sha256"
    # Owners as chown'ed in the rootfs (numeric, no names); order and times fixed.
    tar --create --file "$layer" --directory "$r" --format=gnu --sort=name --mtime=@0 \
        --numeric-owner .
    diff_id=$(sha256sum "$layer" | cut -c1-64)
    ref="rayfarm.local/$name:${diff_id:0:12}"
    echo "RAYFARM_IMAGE_$(tr '[:lower:]' '[:upper:]' <<<"$name")=$ref" >>"$env_file"

    config=$(printf '{"created":"1970-01-01T00:00:00Z","architecture":"%s","os":"linux",%s,%s,%s}' \
        "$arch" \
        "$(printf '"config":{"User":"%s","Env":["PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin","SSL_CERT_FILE=/etc/ssl/certs/ca-certificates.crt"],"Entrypoint":%s,"WorkingDir":"%s"}' \
            "$user" "$entrypoint" "$workdir")" \
        "$(printf '"rootfs":{"type":"layers","diff_ids":["sha256:%s"]}' "$diff_id")" \
        '"history":[{"created":"1970-01-01T00:00:00Z","created_by":"e2e/images.sh"}]')
    cdig=$(printf '%s' "$config" | sha256sum | cut -c1-64)
    if [ -f "$out/$name.tar" ] && [ "$(cat "$out/.$name.config" 2>/dev/null)" = "$cdig" ]; then
        printf '%-8s %-36s unchanged\n' "$name" "$ref"
        rm -f "$layer"
        return 0
    fi

    gzip -n -6 <"$layer" >"$w/layer.tar.gz"
    rm -f "$layer"
    ldig=$(sha256sum "$w/layer.tar.gz" | cut -c1-64)
    lsize=$(stat -c %s "$w/layer.tar.gz")
    mv "$w/layer.tar.gz" "$w/blobs/sha256/$ldig"
    printf '%s' "$config" >"$w/blobs/sha256/$cdig"
    manifest=$(printf '{"schemaVersion":2,"mediaType":"application/vnd.oci.image.manifest.v1+json","config":{"mediaType":"application/vnd.oci.image.config.v1+json","digest":"sha256:%s","size":%s},"layers":[{"mediaType":"application/vnd.oci.image.layer.v1.tar+gzip","digest":"sha256:%s","size":%s}]}' \
        "$cdig" "${#config}" "$ldig" "$lsize")
    mdig=$(printf '%s' "$manifest" | sha256sum | cut -c1-64)
    printf '%s' "$manifest" >"$w/blobs/sha256/$mdig"
    printf '{"schemaVersion":2,"mediaType":"application/vnd.oci.image.index.v1+json","manifests":[{"mediaType":"application/vnd.oci.image.manifest.v1+json","digest":"sha256:%s","size":%s,"annotations":{"io.containerd.image.name":"%s","org.opencontainers.image.ref.name":"%s"}}]}' \
        "$mdig" "${#manifest}" "$ref" "${diff_id:0:12}" >"$w/index.json"
    printf '{"imageLayoutVersion":"1.0.0"}' >"$w/oci-layout"
    tar --create --file "$out/$name.tar.tmp" --directory "$w" --format=gnu --sort=name \
        --mtime=@0 --owner=0 --group=0 --numeric-owner oci-layout index.json blobs
    mv "$out/$name.tar.tmp" "$out/$name.tar"
    echo "$cdig" >"$out/.$name.config"
    rm -rf "$w"
    printf '%-8s %-36s %s\n' "$name" "$ref" "$(du -h "$out/$name.tar" | cut -f1)"
}

# ---- build -----------------------------------------------------------------------------

build() {
    command -v readelf >/dev/null || die "readelf (binutils) is needed"
    case $(uname -m) in
        x86_64) arch=amd64 ;;
        aarch64) arch=arm64 ;;
        *) die "unsupported machine $(uname -m)" ;;
    esac
    [ "$(id -u)" = 0 ] || die "build runs as root (the layers record files owned by 999 and 65532)"
    local t0=$SECONDS
    cd "$repo"
    # The binaries of the test build, not of `cargo build --bins`: without the
    # dev-dependencies tokio loses `test-util` (tower-test, tokio-test), which changes
    # every crate above it, and a second build of that stack would take minutes.
    cargo test --workspace --all-features --no-run
    local bins="${CARGO_TARGET_DIR:-target}/debug"

    # The pause sandbox of the Kubernetes release e2e/cluster/go.mod pins.
    local kv gomod pause_c
    kv=$(awk '$1 == "k8s.io/kubernetes" { print $2; exit }' e2e/cluster/go.mod)
    [ -n "$kv" ] || die "no k8s.io/kubernetes requirement in e2e/cluster/go.mod"
    gomod=$(go env GOMODCACHE)
    pause_c="$gomod/k8s.io/kubernetes@$kv/build/pause/linux/pause.c"
    if [ ! -f "$pause_c" ]; then
        (cd e2e/cluster && go mod download "k8s.io/kubernetes@$kv")
        [ -f "$pause_c" ] || die "$pause_c is missing after go mod download"
    fi
    local coredns
    coredns="$(bash e2e/cluster/build.sh | tail -1)/coredns"
    [ -x "$coredns" ] || die "e2e/cluster/build.sh did not provide $coredns"
    local redis
    redis=$(readlink -f "$(command -v redis-server)") ||
        die "redis-server is needed (apt-get install redis-server)"

    mkdir -p "$out"
    tmp=$(mktemp -d "${TMPDIR:-/tmp}/rayfarm-images.XXXXXX")
    trap 'rm -rf "$tmp"' EXIT
    env_file="$tmp/images.env"
    : >"$env_file"

    local name r
    for name in "${IMAGES[@]}"; do
        r="$tmp/$name.rootfs"
        base_rootfs "$r"
        case $name in
            operator)
                add_exe "$r" "$bins/rayfarm-operator" /usr/local/bin/rayfarm-operator strip
                pack "$name" "$r" 65532:65532 /home/nonroot '["/usr/local/bin/rayfarm-operator"]' ;;
            worker)
                add_exe "$r" "$bins/rayfarm-worker" /usr/local/bin/rayfarm-worker strip
                pack "$name" "$r" 65532:65532 /home/nonroot '["/usr/local/bin/rayfarm-worker"]' ;;
            cli)
                add_exe "$r" "$bins/rayfarm" /usr/local/bin/rayfarm strip
                # The example scenes, read-only for the nonroot user.
                cp -R examples "$r/examples"
                chown -R 0:0 "$r/examples"
                chmod -R u=rwX,go=rX "$r/examples"
                pack "$name" "$r" 65532:65532 /home/nonroot '["/usr/local/bin/rayfarm"]' ;;
            s3)
                add_exe "$r" "$bins/rayfarm-s3" /usr/local/bin/rayfarm-s3 strip
                install -d -m 0755 -o 65532 -g 65532 "$r/data"
                pack "$name" "$r" 65532:65532 /data '["/usr/local/bin/rayfarm-s3"]' ;;
            redis)
                # Debian's redis-server is a link to redis-check-rdb, which picks its mode
                # from argv[0]: the copy is named redis-server.
                add_exe "$r" "$redis" /usr/bin/redis-server
                install -d -m 0755 -o 999 -g 999 "$r/data"
                pack "$name" "$r" 999:999 /data '["/usr/bin/redis-server"]' ;;
            pause)
                gcc -Os -Wall -Werror -static -DVERSION="$kv-rayfarm" -o "$tmp/pause" "$pause_c"
                strip "$tmp/pause"
                add_exe "$r" "$tmp/pause" /pause
                pack "$name" "$r" 65535:65535 / '["/pause"]' ;;
            coredns)
                add_exe "$r" "$coredns" /coredns
                pack "$name" "$r" 65532:65532 / '["/coredns"]' ;;
        esac
        rm -rf "$r"
    done
    mv "$env_file" "$out/images.env"
    echo "wrote $out/images.env ($((SECONDS - t0)) s)"
}

# ---- import ----------------------------------------------------------------------------

import() {
    local sock=$1
    [ -S "$sock" ] || die "$sock is not a socket (is containerd running?)"
    [ -f "$out/images.env" ] || die "$out/images.env is missing: run 'bash e2e/images.sh build' first"
    local ctr=(ctr --address "$sock" --namespace k8s.io)
    local have name var ref archive digest
    have=$("${ctr[@]}" images ls) || die "cannot list the images of containerd at $sock"
    for name in "${IMAGES[@]}"; do
        var="RAYFARM_IMAGE_$(tr '[:lower:]' '[:upper:]' <<<"$name")"
        ref=$(sed -n "s/^$var=//p" "$out/images.env")
        archive="$out/$name.tar"
        [ -n "$ref" ] && [ -f "$archive" ] || die "no $name image in $out: run 'bash e2e/images.sh build'"
        digest=$(tar -xOf "$archive" index.json |
            sed -n 's/.*"digest":"\(sha256:[0-9a-f]*\)".*/\1/p')
        if [ "$(awk -v r="$ref" '$1 == r { print $3 }' <<<"$have")" = "$digest" ]; then
            echo "present  $ref"
            continue
        fi
        "${ctr[@]}" images import "$archive" >/dev/null ||
            die "importing $archive into containerd at $sock failed"
        echo "imported $ref"
    done
}

case ${1:-} in
    build)
        [ $# -eq 1 ] || usage
        build ;;
    import)
        [ $# -eq 2 ] || usage
        import "$2" ;;
    *) usage ;;
esac
