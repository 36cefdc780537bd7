#!/usr/bin/env bash
# Installs the system packages pssfarm needs when they are missing (Debian 12):
#   libllvm19     Dr.Jit's LLVM back end (llvm_ad_rgb); Debian's default LLVM 14/15 aborts Dr.Jit 1.5
#   redis-server  the queue, for `pssfarm up`, the demo and the tests
#   openssl       the certificates of the Redis-over-TLS test (tests/services/test_redis_tls.py)
#   chromium      the browser the web monitor's test drives (tests/monitor/, through Playwright)
#   iproute2      `ip netns` and veth for the multi-host lab (make multihost-test)
# As root it installs them with apt-get; otherwise it stops with a line naming what to install.
set -euo pipefail

missing=()
[ -e /usr/lib/x86_64-linux-gnu/libLLVM.so.19.1 ] || ls /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1 || missing+=(libllvm19)
command -v redis-server >/dev/null 2>&1 || missing+=(redis-server)
command -v openssl >/dev/null 2>&1 || missing+=(openssl)
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
command -v ip >/dev/null 2>&1 || missing+=(iproute2)

source "$(dirname "$0")/apt-install-missing.sh"
install_missing 1 pssfarm "${missing[@]}"
