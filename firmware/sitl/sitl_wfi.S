/*
 * sitl_wfi.S (32-bit x86): what the firmware's `wfi` calls
 * (include/sitl_cpu.h): the lockstep, with every register the surrounding
 * code may hold preserved (the inline `wfi` declares no clobbers): the
 * general registers, the flags and xmm0-7, and a 16-byte aligned stack for
 * the call into C.
 */
	.text
	.globl sitl_wfi_trampoline
	.type sitl_wfi_trampoline, @function
sitl_wfi_trampoline:
	pushfl
	pushal
	movl %esp, %ebp
	andl $-16, %esp
	subl $128, %esp
	movdqu %xmm0, 0(%esp)
	movdqu %xmm1, 16(%esp)
	movdqu %xmm2, 32(%esp)
	movdqu %xmm3, 48(%esp)
	movdqu %xmm4, 64(%esp)
	movdqu %xmm5, 80(%esp)
	movdqu %xmm6, 96(%esp)
	movdqu %xmm7, 112(%esp)
	call sitlWaitForInterrupt
	movdqu 0(%esp), %xmm0
	movdqu 16(%esp), %xmm1
	movdqu 32(%esp), %xmm2
	movdqu 48(%esp), %xmm3
	movdqu 64(%esp), %xmm4
	movdqu 80(%esp), %xmm5
	movdqu 96(%esp), %xmm6
	movdqu 112(%esp), %xmm7
	movl %ebp, %esp
	popal
	popfl
	ret
	.size sitl_wfi_trampoline, .-sitl_wfi_trampoline
	.section .note.GNU-stack,"",@progbits
