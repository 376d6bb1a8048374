/*
 * sitl_board.c: the rest of a board the firmware touches, none of which a
 * simulated module has: the I2C buses answer that no device is there, the
 * LEDs and the buzzer keep their state and show nothing, the watchdog is
 * reloaded by the firmware's idle hook (a hung firmware shows to the bridge as
 * a missing answer instead), no bootloader, no ESC passthrough.
 */
#include <string.h>

#include "i2c_dfu.h"
#include "i2cdev.h"
#include "led.h"
#include "piezo.h"
#include "stm32f4xx.h"

I2cDrv deckBus, sensorsBus;

int i2cdevInit(I2C_Dev *dev) { return 0; }
bool i2cdevRead(I2C_Dev *dev, uint8_t devAddress, uint16_t len, uint8_t *data) { return false; }
bool i2cdevReadReg8(I2C_Dev *dev, uint8_t devAddress, uint8_t memAddress, uint16_t len, uint8_t *data) { return false; }
bool i2cdevReadReg16(I2C_Dev *dev, uint8_t devAddress, uint16_t memAddress, uint16_t len, uint8_t *data) { return false; }
bool i2cdevWrite(I2C_Dev *dev, uint8_t devAddress, uint16_t len, const uint8_t *data) { return false; }
bool i2cdevWriteReg8(I2C_Dev *dev, uint8_t devAddress, uint8_t memAddress, uint16_t len, const uint8_t *data) { return false; }
bool i2cdevWriteReg16(I2C_Dev *dev, uint8_t devAddress, uint16_t memAddress, uint16_t len, const uint8_t *data) { return false; }

static bool leds[LED_NUM];
void ledInit(void) { memset(leds, 0, sizeof(leds)); }
bool ledTest(void) { return true; }
void ledClearAll(void) { memset(leds, 0, sizeof(leds)); }
void ledSetAll(void) { memset(leds, 1, sizeof(leds)); }
void ledSet(led_t led, bool value) {
  if ((int)led >= 0 && led < LED_NUM) leds[led] = value;
}
void ledShowFaultPattern(void) {}

void piezoInit(void) {}
bool piezoTest(void) { return true; }
void piezoSetRatio(uint8_t ratio) {}
void piezoSetFreq(uint16_t freq) {}

void IWDG_ReloadCounter(void) {}
void watchdogInit(void) {}
bool watchdogNormalStartTest(void) { return true; }

void nvicInit(void) {}
void extiInit(void) {}
void adcInit(void) {}

/* no deck controller answers on the deck bus (i2c_dfu.c's transfers) */
bool dfu_i2c_write(const uint8_t i2cAddr, const uint32_t memAddr, const uint8_t *buffer, const uint32_t length) { return false; }
bool dfu_i2c_read(const uint8_t i2cAddr, const uint32_t memAddr, uint8_t *buffer, const uint32_t length) { return false; }

void check_enter_bootloader(void) {}
void passthroughInit(void) {}
