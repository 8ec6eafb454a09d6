/*
 * rm_msgs.c - the one compiled copy of the generated message dispatchers (rm_msg_encode,
 * rm_msg_decode, rm_msg_size, rm_msg_is_routed, rm_msg_check). The layouts live in
 * shared/protocol.json; tools/gen_protocol.py writes build/gen/rm_msgs.h. The firmware node
 * links only rm_msg_check (it reads and writes payloads in place, docs/node.md); the codec
 * is for the host, the C tests and the fuzzer.
 */
#define RM_MSGS_IMPLEMENTATION
#include "rm_msgs.h"
