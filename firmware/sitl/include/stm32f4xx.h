/*
 * stm32f4xx.h for the firmware in the loop: what the firmware's headers need
 * of the STM32F405's register definitions to compile natively. No peripheral
 * exists here: the hardware layer (the .c files of firmware/sitl) replaces every driver
 * that would touch one, so these types are only ever named, never accessed,
 * except SCB->ICSR (always 0: the firmware runs in thread context) and the
 * watchdog reload.
 */
#ifndef SITL_STM32F4XX_H
#define SITL_STM32F4XX_H

#include <stdint.h>

typedef enum { RESET = 0, SET = !RESET } FlagStatus, ITStatus;
typedef enum { DISABLE = 0, ENABLE = !DISABLE } FunctionalState;
typedef enum { ERROR = 0, SUCCESS = !ERROR } ErrorStatus;
typedef int32_t IRQn_Type;

typedef struct { volatile uint32_t MODER, OTYPER, OSPEEDR, PUPDR, IDR, ODR, BSRRL_BSRRH, LCKR, AFR[2]; } GPIO_TypeDef;
typedef struct { volatile uint32_t CR1, CR2, SMCR, DIER, SR, EGR, CCMR1, CCMR2, CCER, CNT, PSC, ARR, RCR, CCR1, CCR2, CCR3, CCR4, BDTR, DCR, DMAR, OR; } TIM_TypeDef;
typedef struct { volatile uint32_t CR, NDTR, PAR, M0AR, M1AR, FCR; } DMA_Stream_TypeDef;
typedef struct { volatile uint32_t CR1, CR2, OAR1, OAR2, DR, SR1, SR2, CCR, TRISE, FLTR; } I2C_TypeDef;
typedef struct { volatile uint32_t SR, DR, BRR, CR1, CR2, CR3, GTPR; } USART_TypeDef;
typedef struct { volatile uint32_t CR1, CR2, SR, DR, CRCPR, RXCRCR, TXCRCR, I2SCFGR, I2SPR; } SPI_TypeDef;
typedef struct { volatile uint32_t CPUID, ICSR, VTOR, AIRCR, SCR, CCR; volatile uint8_t SHP[12]; volatile uint32_t SHCSR, CFSR, HFSR, DFSR, MMFAR, BFAR, AFSR; } SCB_Type;
typedef struct { uint16_t TIM_OCMode, TIM_OutputState, TIM_OutputNState; uint32_t TIM_Pulse; uint16_t TIM_OCPolarity, TIM_OCNPolarity, TIM_OCIdleState, TIM_OCNIdleState; } TIM_OCInitTypeDef;
typedef struct { uint32_t DMA_Channel, DMA_PeripheralBaseAddr, DMA_Memory0BaseAddr, DMA_DIR, DMA_BufferSize, DMA_PeripheralInc, DMA_MemoryInc, DMA_PeripheralDataSize, DMA_MemoryDataSize, DMA_Mode, DMA_Priority, DMA_FIFOMode, DMA_FIFOThreshold, DMA_MemoryBurst, DMA_PeripheralBurst; } DMA_InitTypeDef;

typedef struct { volatile uint32_t DHCSR, DCRSR, DCRDR, DEMCR; } CoreDebug_Type;

extern SCB_Type sitlScb;
extern CoreDebug_Type sitlCoreDebug;
#define SCB (&sitlScb)
#define CoreDebug (&sitlCoreDebug)
#define SCB_ICSR_VECTACTIVE_Msk 0x1FFUL
#define CoreDebug_DHCSR_C_DEBUGEN_Msk 1UL

/* a reset ends the firmware process (sitl_cpu.c) */
void NVIC_SystemReset(void) __attribute__((noreturn));

/* the independent watchdog: the idle hook reloads it (watchdog.h: IWDG_ReloadCounter) */
void IWDG_ReloadCounter(void);

/* the GPIO pins the firmware's headers name (only as constants) */
#define GPIO_Pin_0 ((uint16_t)0x0001)
#define GPIO_Pin_1 ((uint16_t)0x0002)
#define GPIO_Pin_2 ((uint16_t)0x0004)
#define GPIO_Pin_3 ((uint16_t)0x0008)
#define GPIO_Pin_4 ((uint16_t)0x0010)
#define GPIO_Pin_5 ((uint16_t)0x0020)
#define GPIO_Pin_6 ((uint16_t)0x0040)
#define GPIO_Pin_7 ((uint16_t)0x0080)
#define GPIO_Pin_8 ((uint16_t)0x0100)
#define GPIO_Pin_9 ((uint16_t)0x0200)
#define GPIO_Pin_10 ((uint16_t)0x0400)
#define GPIO_Pin_11 ((uint16_t)0x0800)
#define GPIO_Pin_12 ((uint16_t)0x1000)
#define GPIO_Pin_13 ((uint16_t)0x2000)
#define GPIO_Pin_14 ((uint16_t)0x4000)
#define GPIO_Pin_15 ((uint16_t)0x8000)

#endif /* SITL_STM32F4XX_H */
