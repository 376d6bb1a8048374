/*
 * sitl_radio.c: the radio (the nRF51 and its syslink, radiolink.h) and the
 * other links of a board, as the firmware in the loop has them.
 *
 * One CRTP packet from the bridge is one radio packet: it goes into the
 * firmware's CRTP delivery queue as radiolink.c puts it there
 * (RADIOLINK_CRTP_QUEUE_SIZE, 5; a packet that finds it full is counted and
 * dropped, where the board would assert), and the CRTP packets the firmware
 * sends go out to the bridge after each answer. The downlink is not tied to
 * uplink packets (the board's nRF51 answers only in acknowledgements): over
 * UDP nothing polls; the bridge can close it (sitl_wire.h: LINK) and then
 * sendPacket refuses, as radiolink.c's does with its queue full. A null packet
 * (0xff, cflib's UDP scan) is answered with one, as the nRF51 acknowledges
 * every packet. No USB cable, no one-wire deck memories (no deck attached).
 */
#include <string.h>

#include "FreeRTOS.h"
#include "queue.h"
#include "task.h"

#include "config.h"
#include "crtp.h"
#include "log.h"
#include "ow.h"
#include "radiolink.h"
#include "static_mem.h"
#include "syslink.h"
#include "uart_syslink.h"
#include "usblink.h"

#include "sitl.h"

#define RADIOLINK_CRTP_QUEUE_SIZE 5 /* radiolink.c */
#define RADIO_ACTIVITY_TIMEOUT_MS CONFIG_RADIO_ACTIVITY_TIMEOUT_MS

static xQueueHandle crtpPacketDelivery;
STATIC_MEM_QUEUE_ALLOC(crtpPacketDelivery, RADIOLINK_CRTP_QUEUE_SIZE, sizeof(CRTPPacket));
static bool isInit;
static uint8_t rssi = 40; /* a good link (-40 dBm) */
static bool isConnected;
static uint32_t lastPacketTick;
static uint16_t countRxUnicast, countRxBroadcast, countRxDropped;

static bool radioIsConnected(void) { return (xTaskGetTickCount() - lastPacketTick) < M2T(RADIO_ACTIVITY_TIMEOUT_MS); }

static int radioSetEnable(bool enable) { return 0; }

static int radioSend(CRTPPacket *p) { return sitlRadioSend(p); }

static int radioReceive(CRTPPacket *p) {
  if (crtpPacketDelivery != 0 && xQueueReceive(crtpPacketDelivery, p, M2T(100)) == pdTRUE) return 0;
  return -1;
}

static struct crtpLinkOperations radioLink = {
    .setEnable = radioSetEnable,
    .sendPacket = radioSend,
    .receivePacket = radioReceive,
    .isConnected = radioIsConnected,
};

void sitlRadioReceive(const uint8_t *crtp, uint8_t len) {
  lastPacketTick = xTaskGetTickCount();
  isConnected = true;
  if (len == 1 && crtp[0] == 0xFF) { /* a null packet: the radio acknowledges it, the STM32 never sees it */
    CRTPPacket ack = {.size = 0, .header = 0xFF};
    sitlRadioSend(&ack);
    return;
  }
  CRTPPacket p;
  memset(&p, 0, sizeof(p));
  p.size = (uint8_t)(len - 1);
  memcpy(&p.header, crtp, len);
  if (crtpPacketDelivery != 0 && xQueueSend(crtpPacketDelivery, &p, 0) == pdTRUE) countRxUnicast++;
  else countRxDropped++;
}

void radiolinkInit(void) {
  if (isInit) return;
  crtpPacketDelivery = STATIC_MEM_QUEUE_CREATE(crtpPacketDelivery);
  isInit = true;
}

bool radiolinkTest(void) { return isInit; }
void radiolinkSetChannel(uint8_t channel) {}
void radiolinkSetDatarate(uint8_t datarate) {}
void radiolinkSetAddress(uint64_t address) {}
void radiolinkSetPowerDbm(int8_t powerDbm) {}
void radiolinkSyslinkDispatch(SyslinkPacket *slp) {}
struct crtpLinkOperations *radiolinkGetLink(void) { return &radioLink; }
bool radiolinkSendP2PPacketBroadcast(P2PPacket *p2pp) { return false; }
void p2pRegisterCB(P2PCallback cb) {}

/* syslink: the nRF51's other services (power, one-wire, version) are not there; requests go nowhere */
void syslinkInit(void) {}
bool syslinkTest(void) { return true; }
bool isSyslinkUp(void) { return true; }
int syslinkSendPacket(SyslinkPacket *slp) { return 0; }
void uartslkInit(void) {}
bool uartslkTest(void) { return true; }
void uartslkEnableIncoming(void) {}
void uartslkPauseRx(void) {}
void uartslkResumeRx(void) {}

/* no USB cable */
void usblinkInit(void) {}
bool usblinkTest(void) { return true; }

/* one-wire: the deck memories; no deck is attached */
void owInit(void) {}
void owSyslinkReceive(SyslinkPacket *slp) {}
bool owScan(uint8_t *nMem) {
  *nMem = 0;
  return true;
}
bool owGetinfo(uint8_t selectMem, OwSerialNum *serialNum) { return false; }
bool owRead(uint8_t selectMem, uint16_t address, uint8_t length, uint8_t *data) { return false; }
bool owWrite(uint8_t selectMem, uint16_t address, uint8_t length, const uint8_t *data) { return false; }

LOG_GROUP_START(radio)
LOG_ADD_CORE(LOG_UINT8, rssi, &rssi)
LOG_ADD_CORE(LOG_UINT8, isConnected, &isConnected)
LOG_ADD_CORE(LOG_UINT16, numRxBc, &countRxBroadcast)
LOG_ADD_CORE(LOG_UINT16, numRxUc, &countRxUnicast)
LOG_ADD(LOG_UINT16, numRxDrop, &countRxDropped)
LOG_GROUP_STOP(radio)
