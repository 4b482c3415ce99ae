/* systick.h - SysTick as the firmware's clock and instruction counter (docs/pil.md).
 * Under QEMU -icount shift=10 one instruction takes 1024 ns of virtual time and one SysTick tick
 * (25 MHz processor clock) 40 ns, so instructions = round(ticks * 40 / 1024), exact for windows up
 * to one reload period (SYST_PERIOD ticks = 100 ms, about 97 000 instructions). */
#ifndef SYSTICK_H
#define SYSTICK_H

#include <stdint.h>

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)
#define SYST_TICK_HZ 25000000u
#define SYST_PERIOD (SYST_TICK_HZ / 10u)      /* reload: a wrap every 100 ms */

/** Ticks from SysTick value a to the later value b (it counts down, period SYST_PERIOD). */
static inline uint32_t systick_delta(uint32_t a, uint32_t b)
{
    return a >= b ? a - b : a + SYST_PERIOD - b;
}

/** Instructions in a window of d ticks under -icount shift=10 (round half up). */
static inline uint32_t ticks_to_insn(uint32_t d)
{
    return (uint32_t)(((uint64_t)d * 40u + 512u) >> 10);
}

/** out = instructions executed by the statement call (compiler barriers keep it inside). */
#define SYSTICK_MEASURE(out, call) do { \
        uint32_t t0_, t1_; \
        __asm__ volatile("" ::: "memory"); \
        t0_ = SYST_CVR; \
        __asm__ volatile("" ::: "memory"); \
        call; \
        __asm__ volatile("" ::: "memory"); \
        t1_ = SYST_CVR; \
        __asm__ volatile("" ::: "memory"); \
        (out) = ticks_to_insn(systick_delta(t0_, t1_)); \
    } while (0)

#endif
