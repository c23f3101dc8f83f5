/*
 * Makes a process see a CPU without AVX-512, for measuring the AVX2 paths of two runtimes
 * (ours and onnxruntime's) side by side on an AVX-512 machine.
 *
 * Build and use (Linux x86-64 with CPUID faulting, `grep cpuid_fault /proc/cpuinfo`):
 *
 *   gcc -O2 -shared -fPIC -o /tmp/avx2-only.so scripts/avx2-only.c
 *   LD_PRELOAD=/tmp/avx2-only.so tello-yaw bench --json ...
 *   LD_PRELOAD=/tmp/avx2-only.so python3 scripts/bench-onnxruntime.py ...
 *
 * At load it turns on CPUID faulting for the process (arch_prctl ARCH_SET_CPUID 0, inherited
 * by threads created later): every CPUID instruction then raises SIGSEGV, which the handler
 * answers by running CPUID itself (faulting briefly off) and clearing the AVX-512 feature bits
 * of leaf 7 (and the AVX-512 state bits of leaf 0xD's XCR0 mask), so feature detection
 * (Rust's `is_x86_feature_detected!`, onnxruntime's MLAS and cpuinfo) picks the AVX2 kernels.
 * Nothing else changes: the hot loops run at full speed, CPUID is only called at start.
 * A program that later installs its own SIGSEGV handler (Python's faulthandler, for one) would
 * die at its next CPUID: the two benchmark commands do not.
 * Says so on stderr when CPUID faulting is not available (then nothing changes). Glibc chooses its string functions
 * before this library loads, so those keep their AVX-512 variants (both processes alike).
 */
#define _GNU_SOURCE
#include <asm/prctl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <sys/syscall.h>
#include <ucontext.h>
#include <unistd.h>

static int set_cpuid(int on) { return (int)syscall(SYS_arch_prctl, ARCH_SET_CPUID, on); }

static void on_segv(int sig, siginfo_t *info, void *ctx_) {
    ucontext_t *ctx = (ucontext_t *)ctx_;
    greg_t *r = ctx->uc_mcontext.gregs;
    const unsigned char *ip = (const unsigned char *)r[REG_RIP];
    (void)info;
    if (ip[0] != 0x0f || ip[1] != 0xa2) {
        /* Not a CPUID: a real fault. Restore the default action and let it happen again. */
        signal(sig, SIG_DFL);
        return;
    }
    uint32_t leaf = (uint32_t)r[REG_RAX], sub = (uint32_t)r[REG_RCX];
    uint32_t a, b, c, d;
    set_cpuid(1);
    __asm__ volatile("cpuid" : "=a"(a), "=b"(b), "=c"(c), "=d"(d) : "a"(leaf), "c"(sub));
    set_cpuid(0);
    if (leaf == 7 && sub == 0) {
        /* EBX: avx512f 16, dq 17, ifma 21, pf 26, er 27, cd 28, bw 30, vl 31. */
        b &= ~((1u << 16) | (1u << 17) | (1u << 21) | (1u << 26) | (1u << 27) | (1u << 28) |
               (1u << 30) | (1u << 31));
        /* ECX: vbmi 1, vbmi2 6, vnni 11, bitalg 12, vpopcntdq 14. */
        c &= ~((1u << 1) | (1u << 6) | (1u << 11) | (1u << 12) | (1u << 14));
        /* EDX: 4vnniw 2, 4fmaps 3, vp2intersect 8, fp16 23. */
        d &= ~((1u << 2) | (1u << 3) | (1u << 8) | (1u << 23));
    } else if (leaf == 7 && sub == 1) {
        a &= ~(1u << 5); /* avx512_bf16 */
    } else if (leaf == 0xd && sub == 0) {
        a &= ~(0xe0u); /* opmask, ZMM_Hi256, Hi16_ZMM state */
    }
    r[REG_RAX] = a;
    r[REG_RBX] = b;
    r[REG_RCX] = c;
    r[REG_RDX] = d;
    r[REG_RIP] += 2;
}

__attribute__((constructor)) static void avx2_only_init(void) {
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_sigaction = on_segv;
    sa.sa_flags = SA_SIGINFO | SA_NODEFER;
    sigemptyset(&sa.sa_mask);
    if (sigaction(SIGSEGV, &sa, NULL) != 0 || set_cpuid(0) != 0) {
        fprintf(stderr, "avx2-only: CPUID faulting is not available here; features unchanged\n");
        return;
    }
}
