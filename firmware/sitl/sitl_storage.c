/*
 * sitl_storage.c: the board's EEPROM (eeprom.h; a 24AA64, 8 KiB on I2C), in
 * RAM and blank (0xff) at power-on. The firmware's own config block
 * (configblockeeprom.c: radio channel, address, trims) and persistent
 * parameter storage (storage.c on kve) run on it unchanged, so a module
 * boots with the firmware's defaults and forgets on power-off.
 */
#include <string.h>

#include "eeprom.h"

#define EEPROM_BYTES 8192

static uint8_t eeprom[EEPROM_BYTES];
static bool isInit;

bool eepromInit(I2C_Dev *i2cPort) {
  if (!isInit) memset(eeprom, 0xFF, sizeof(eeprom));
  isInit = true;
  return true;
}

bool eepromTest(void) { return isInit; }
bool eepromTestConnection(void) { return isInit; }

bool eepromReadBuffer(uint8_t *buffer, uint16_t readAddr, uint16_t len) {
  if ((uint32_t)readAddr + len > EEPROM_BYTES) return false;
  memcpy(buffer, &eeprom[readAddr], len);
  return true;
}

bool eepromWriteBuffer(const uint8_t *buffer, uint16_t writeAddr, uint16_t len) {
  if ((uint32_t)writeAddr + len > EEPROM_BYTES) return false;
  memcpy(&eeprom[writeAddr], buffer, len);
  return true;
}

bool eepromWritePage(uint8_t *buffer, uint16_t writeAddr) { return false; }
