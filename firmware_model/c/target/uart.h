/* uart.h - CMSDK APB UART0 of mps2-an386 at 0x40004000 (RX interrupt = IRQ 0), polled TX,
 * RX by waiting in wfi on the pending RX interrupt with PRIMASK set. */
#ifndef UART_H
#define UART_H

#include <stdint.h>

void uart_init(void);
/** Write n bytes (waits while TXFULL). */
void uart_write(const uint8_t *p, uint32_t n);
/** 1 and *b = the byte if one is waiting, else 0 (clears the RX interrupt). */
int uart_getc(uint8_t *b);
/** Sleep in wfi until a byte is waiting or another interrupt (SysTick wrap) is pending. */
void uart_wait(void);
/** RX overruns counted by the UART (STATE bit 3), cleared on read. */
uint32_t uart_overruns(void);

#endif
