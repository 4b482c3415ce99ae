/* uart.c - CMSDK APB UART0 driver (docs/pil.md: registers measured on QEMU 7.2). */
#include "uart.h"

#define UART0_BASE 0x40004000u
#define UART_DATA (*(volatile uint32_t *)(UART0_BASE + 0x0u))
#define UART_STATE (*(volatile uint32_t *)(UART0_BASE + 0x4u))
#define UART_CTRL (*(volatile uint32_t *)(UART0_BASE + 0x8u))
#define UART_INTSTATUS (*(volatile uint32_t *)(UART0_BASE + 0xCu))
#define UART_BAUDDIV (*(volatile uint32_t *)(UART0_BASE + 0x10u))
#define STATE_TXFULL 1u
#define STATE_RXFULL 2u
#define STATE_RXOVR 8u
#define CTRL_TXEN 1u
#define CTRL_RXEN 2u
#define CTRL_RXIE 8u
#define NVIC_ISER0 (*(volatile uint32_t *)0xE000E100u)
#define NVIC_ICPR0 (*(volatile uint32_t *)0xE000E280u)

static uint32_t overruns;

void uart_init(void)
{
    __asm__ volatile("cpsid i" ::: "memory");    /* interrupts only wake wfi, no handler runs */
    UART_BAUDDIV = 16u;                           /* QEMU ignores the rate; a valid divider */
    UART_CTRL = CTRL_TXEN | CTRL_RXEN | CTRL_RXIE;
    NVIC_ISER0 = 1u;                              /* IRQ 0: UART0 RX */
}

void uart_write(const uint8_t *p, uint32_t n)
{
    uint32_t i;
    for (i = 0; i < n; i++) {
        while (UART_STATE & STATE_TXFULL) {
        }
        UART_DATA = p[i];
    }
}

int uart_getc(uint8_t *b)
{
    uint32_t s = UART_STATE;
    if (s & STATE_RXOVR) {
        overruns++;
        UART_STATE = STATE_RXOVR;                 /* write 1 to clear */
    }
    if (!(s & STATE_RXFULL)) {
        return 0;
    }
    *b = (uint8_t)(UART_DATA & 0xFFu);
    UART_INTSTATUS = 2u;                          /* clear the RX interrupt */
    NVIC_ICPR0 = 1u;
    return 1;
}

void uart_wait(void)
{
    if (!(UART_STATE & STATE_RXFULL)) {
        __asm__ volatile("wfi" ::: "memory");
    }
}

uint32_t uart_overruns(void)
{
    return overruns;
}
